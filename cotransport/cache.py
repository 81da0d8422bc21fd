"""Results that cost seconds to compute and depend only on what they are
computed from, kept on disk between processes: what the UR5e's joints
certify along a task's way (``CapabilityCache``, ``systems/arm``) and a
scene's guarantee entry (``diagrams/guarantee.py``).

An entry is one JSON file, ``FOLDER/CODE/NAME/KEY.json``: KEY a digest of
the content that decides it (:func:`content_digest`), CODE the version of
the code that computes it (:func:`code_version`: a digest of that code's
source, so an edit misses once and a stale entry is never served).
FOLDER is ``$COTRANSPORT_CACHE_DIR``, else ``$XDG_CACHE_HOME/cotransport``,
else ``~/.cache/cotransport``; ``COTRANSPORT_CACHE_DIR=off`` keeps entries
in this process's memory only. A write is atomic (a temporary file in the
folder, then ``os.replace``); an entry that does not parse or whose key,
code or checksum does not match is recomputed and rewritten, never trusted.
A folder that cannot be written is warned about once and the process goes
on with its memory alone. ``docs/architecture.md`` (*Fixed costs*) says
why the code version is a digest of source.
"""

from __future__ import annotations

import contextlib
import dataclasses as dc
import functools
import hashlib
import importlib.metadata
import importlib.util
import json
import logging
import os
import tempfile
from pathlib import Path

import numpy as np

ENVIRONMENT = "COTRANSPORT_CACHE_DIR"
OFF = "off"

# What computes the cached results: every module of these packages and these
# modules (their source), and the versions of what they call.
CODE_PACKAGES = ("cotransport.systems",)
CODE_MODULES = ("cotransport.diagrams.guarantee", "cotransport.diagrams.settings", "cotransport.cache")
CODE_DISTRIBUTIONS = ("drake", "numpy", "airo-models")  # the plant and the IK, the arithmetic, the UR5e's model


def cache_folder() -> Path | None:
    """Where entries are kept (see the module doc); None: memory only."""
    given = os.environ.get(ENVIRONMENT)
    if given is not None:
        return None if given.strip().lower() == OFF else Path(given).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "cotransport"


def content(value) -> bytes:
    """The bytes of what a value holds, for a digest: numbers as float64,
    text as UTF-8, a dataclass as its class's name and its fields, each
    tagged with its kind and size."""
    if value is None:
        return b"N;"
    if isinstance(value, str):
        return b"s%d:" % len(value.encode()) + value.encode()
    if dc.is_dataclass(value):
        name = f"{type(value).__module__}.{type(value).__qualname__}"
        return b"d" + content(name) + b"(" + b"".join(content(getattr(value, f.name)) for f in dc.fields(value)) + b")"
    if isinstance(value, dict):
        return b"m(" + b"".join(content(str(k)) + content(v) for k, v in sorted(value.items(), key=str)) + b")"
    if isinstance(value, (list, tuple)) and not all(isinstance(v, (int, float, np.number)) for v in value):
        return b"l(" + b"".join(content(v) for v in value) + b")"
    array = np.asarray(value, float)
    return b"a%s:" % str(array.shape).encode() + array.tobytes()


def content_digest(*parts) -> str:
    """A digest (hex) of the content of ``parts`` (:func:`content`)."""
    return hashlib.sha256(b"".join(content(part) for part in parts)).hexdigest()


def source_digest(paths) -> str:
    """A digest of files' names and bytes, in the order given."""
    h = hashlib.sha256()
    for path in paths:
        data = Path(path).read_bytes()
        h.update(b"%d:%s%d:" % (len(Path(path).name), Path(path).name.encode(), len(data)) + data)
    return h.hexdigest()


def _sources(packages, modules) -> list:
    paths = []
    for package in packages:
        root = Path(importlib.util.find_spec(package).origin).parent
        paths += sorted(p for p in root.rglob("*.py") if "__pycache__" not in p.parts)
    return paths + [Path(importlib.util.find_spec(m).origin) for m in modules]


@functools.cache
def code_version() -> str:
    """The version of the code that computes the cached results: a digest of
    the source of :data:`CODE_PACKAGES` and :data:`CODE_MODULES`, with the
    versions of :data:`CODE_DISTRIBUTIONS` (a variant defined elsewhere:
    :func:`outside_source`, in its entry's key)."""
    versions = []
    for name in CODE_DISTRIBUTIONS:
        try:
            versions.append(f"{name}=={importlib.metadata.version(name)}")
        except importlib.metadata.PackageNotFoundError:
            versions.append(f"{name} absent")
    sources = _sources(CODE_PACKAGES, CODE_MODULES)
    return hashlib.sha256((";".join(versions) + source_digest(sources)).encode()).hexdigest()


def outside_source(*objects) -> str | None:
    """A digest of the source of the modules that define the classes of
    ``objects`` outside the code :func:`code_version` reads (a variant
    registered from outside the package): "" when there are none, None when
    one has no source file to read (its results are then not kept)."""
    inside = CODE_PACKAGES + CODE_MODULES
    outside = sorted({type(o).__module__ for o in objects} - set(inside))
    outside = [m for m in outside if not m.startswith(tuple(p + "." for p in CODE_PACKAGES))]
    paths = []
    for module in outside:
        try:
            spec = importlib.util.find_spec(module)
        except (ImportError, ValueError):
            return None
        if spec is None or not spec.origin or not Path(spec.origin).is_file():
            return None
        paths.append(Path(spec.origin))
    return source_digest(paths) if paths else ""


def _checksum(value) -> str:
    return hashlib.sha256(json.dumps(value, sort_keys=True).encode()).hexdigest()


class DiskStore:
    """Entries of one kind (``name``), by key, in memory and on disk (see the
    module doc). ``code``: the code version (default :func:`code_version`);
    ``folder``: the cache folder (default :func:`cache_folder`, read at each
    use). ``hits``, ``misses`` and ``corrupt`` count what :meth:`fetch` found
    on disk."""

    _warned: set = set()  # the folders already warned about, in this process

    def __init__(self, name: str, code: str | None = None, folder: Path | None = None):
        self.name, self._code, self._folder = name, code, folder
        self._memory: dict[tuple, str] = {}
        self.hits = self.misses = self.corrupt = 0

    @property
    def code(self) -> str:
        return self._code or code_version()

    def path(self, key: str) -> Path | None:
        """The entry's file (None: memory only)."""
        folder = self._folder if self._folder is not None else cache_folder()
        return None if folder is None else Path(folder) / self.code[:20] / self.name / f"{key}.json"

    def fetch(self, key: str, compute, decode=lambda value: value):
        """``decode(value)`` of the entry ``key``: from memory, else from its
        file, else ``compute()`` (a JSON value), kept in both."""
        path = self.path(key)
        found = self._memory.get((path, key))
        if found is None and path is not None:
            found = self._read(path, key)
        if found is not None:
            try:
                return decode(json.loads(found))
            except (ValueError, KeyError, TypeError, IndexError):
                self.corrupt += 1  # a checksum collision or a decoder that changed: recompute
        value = compute()
        text = json.dumps(value)
        self._memory[(path, key)] = text
        if path is not None:
            self._write(path, key, value)
        return decode(json.loads(text))

    def _read(self, path: Path, key: str) -> str | None:
        try:
            raw = path.read_bytes()
        except OSError:  # none yet (or unreadable): computed
            self.misses += 1
            return None
        try:
            entry = json.loads(raw)
            valid = (isinstance(entry, dict) and entry.get("key") == key and entry.get("code") == self.code
                     and entry.get("name") == self.name and entry.get("sha256") == _checksum(entry.get("value")))
        except ValueError:
            valid = False
        if not valid:
            self.corrupt += 1
            logging.getLogger("cotransport").warning("cache entry %s was corrupt: recomputed", path)
            return None
        self.hits += 1
        text = json.dumps(entry["value"])
        self._memory[(path, key)] = text
        return text

    def _write(self, path: Path, key: str, value) -> None:
        entry = {"name": self.name, "key": key, "code": self.code, "sha256": _checksum(value), "value": value}
        temporary = None
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{key[:16]}.", suffix=".tmp")
            with os.fdopen(handle, "w") as f:
                json.dump(entry, f)
            os.replace(temporary, path)
        except OSError as e:
            if temporary is not None:
                with contextlib.suppress(OSError):
                    os.unlink(temporary)
            folder = str(path.parents[2])
            if folder not in DiskStore._warned:
                DiskStore._warned.add(folder)
                logging.getLogger("cotransport").warning(
                    "cannot write the cache in %s (%s): results are kept in memory only (%s=off says so)",
                    folder, e, ENVIRONMENT)

    def forget(self) -> None:
        """Drop what this process holds in memory (the files stay)."""
        self._memory.clear()
