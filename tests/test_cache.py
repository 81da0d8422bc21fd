"""The disk cache of fixed costs (cotransport/cache.py): an entry computed
once is read by the next process, a changed content or code version misses,
a corrupt file is recomputed; the guarantee and the UR5e's capability read
from it equal what is computed."""

import json
import logging
import os
import subprocess
import sys

import numpy as np
import pytest

from cotransport import cache
from cotransport.cache import DiskStore, cache_folder, code_version, content_digest, source_digest
from cotransport.diagrams import guarantee as guarantee_module
from cotransport.diagrams.scenario import load_scenario, shipped_scenario
from cotransport.diagrams.settings import CAPABILITIES, arm_limits


class Counted:
    """A computation that counts its calls."""

    def __init__(self, value):
        self.value, self.calls = value, 0

    def __call__(self):
        self.calls += 1
        return self.value


VALUE = {"scale": 0.1912, "region": [[0.1, -0.25, 0.2], [0.7, 0.4, 0.6]], "reason": "", "poses": 343}


def test_an_entry_computed_once_is_read_by_the_next_process(tmp_path):
    compute = Counted(VALUE)
    first = DiskStore("t", code="c1", folder=tmp_path)
    assert first.fetch("k", compute) == VALUE and compute.calls == 1 and first.misses == 1
    assert first.fetch("k", compute) == VALUE and compute.calls == 1  # this process's memory
    second = DiskStore("t", code="c1", folder=tmp_path)  # a new process: nothing in memory
    assert second.fetch("k", compute) == VALUE and compute.calls == 1 and second.hits == 1
    entry = json.loads(second.path("k").read_text())
    assert entry["key"] == "k" and entry["code"] == "c1" and entry["value"] == VALUE


def test_a_changed_content_or_code_version_misses(tmp_path):
    compute = Counted(VALUE)
    DiskStore("t", code="c1", folder=tmp_path).fetch("k", compute)
    DiskStore("t", code="c1", folder=tmp_path).fetch("other", compute)
    assert compute.calls == 2
    store = DiskStore("t", code="c2", folder=tmp_path)
    store.fetch("k", compute)
    assert compute.calls == 3 and store.misses == 1 and store.hits == 0
    assert content_digest(np.array([0.3, 0.2]), "box") != content_digest(np.array([0.3, 0.2 + 1e-12]), "box")


def test_the_code_version_is_a_digest_of_the_source_that_computes_the_entries(tmp_path):
    paths = [tmp_path / "a.py", tmp_path / "b.py"]
    for path in paths:
        path.write_text("SCALE = 1.0\n")
    before = source_digest(paths)
    paths[1].write_text("SCALE = 1.5\n")
    assert source_digest(paths) != before
    read = {p.name for p in cache._sources(cache.CODE_PACKAGES, cache.CODE_MODULES)}
    assert {"capability.py", "filter.py", "corridor.py", "guarantee.py", "settings.py", "cache.py"} <= read
    assert len(code_version()) == 64


@pytest.mark.parametrize("damage", ["garbage", "truncated", "value changed", "another key", "empty"])
def test_a_corrupt_entry_is_recomputed_and_rewritten(tmp_path, damage, caplog):
    compute = Counted(VALUE)
    store = DiskStore("t", code="c1", folder=tmp_path)
    store.fetch("k", compute)
    path = store.path("k")
    text = path.read_text()
    entry = json.loads(text)
    if damage == "garbage":
        path.write_bytes(b"\x00\xff not json")
    elif damage == "truncated":
        path.write_text(text[: len(text) // 2])
    elif damage == "value changed":  # valid JSON, its checksum no longer matches
        entry["value"]["scale"] = 1.9
        path.write_text(json.dumps(entry))
    elif damage == "another key":
        entry["key"] = "j"
        path.write_text(json.dumps(entry))
    else:
        path.write_text("")
    fresh = DiskStore("t", code="c1", folder=tmp_path)
    with caplog.at_level(logging.WARNING, logger="cotransport"):
        assert fresh.fetch("k", compute) == VALUE
    assert compute.calls == 2 and fresh.corrupt == 1 and "corrupt" in caplog.text
    again = DiskStore("t", code="c1", folder=tmp_path)
    assert again.fetch("k", compute) == VALUE and again.hits == 1 and compute.calls == 2


def test_an_unwritable_folder_is_warned_about_and_the_value_still_computed(tmp_path, caplog):
    blocked = tmp_path / "a_file"
    blocked.write_text("")
    store = DiskStore("t", code="c1", folder=blocked / "cache")
    with caplog.at_level(logging.WARNING, logger="cotransport"):
        assert store.fetch("k", Counted(VALUE)) == VALUE
    assert "cannot write the cache" in caplog.text
    assert not any(p.suffix == ".tmp" for p in tmp_path.rglob("*"))


def test_the_cache_folder_comes_from_the_environment(monkeypatch, tmp_path):
    monkeypatch.setenv(cache.ENVIRONMENT, str(tmp_path / "here"))
    assert cache_folder() == tmp_path / "here"
    monkeypatch.setenv(cache.ENVIRONMENT, "off")
    assert cache_folder() is None and DiskStore("t").path("k") is None
    compute = Counted(VALUE)
    DiskStore("t").fetch("k", compute)
    DiskStore("t").fetch("k", compute)
    assert compute.calls == 2  # memory only: a new store (process) computes again
    monkeypatch.delenv(cache.ENVIRONMENT)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache_folder() == tmp_path / "xdg" / "cotransport"
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert cache_folder() == tmp_path / "home" / ".cache" / "cotransport"


def _forget():
    guarantee_module.GUARANTEES.forget()
    CAPABILITIES.forget()


def test_the_guarantee_and_the_arm_s_capability_from_disk_equal_the_computed_ones(monkeypatch, tmp_path):
    """Fig. 4 with the UR5e as a plant: computed into an empty cache, then read
    back by a process that holds nothing in memory, equal to the last bit;
    the panel moved by a millimetre is computed anew."""
    monkeypatch.setenv(cache.ENVIRONMENT, str(tmp_path))
    _forget()
    scenario = load_scenario(shipped_scenario("fig4_wall_unknown_to_human"), **{"robot.arm": "dynamic"})
    store, capabilities = guarantee_module.GUARANTEES, CAPABILITIES.store
    misses, hits = store.misses, store.hits
    computed = guarantee_module.guarantee(scenario)
    capability = arm_limits(scenario).joints.along_the_way()
    assert store.misses == misses + 1 and computed["scale"] > 0 and computed["poses_checked"] > 100
    _forget()
    capability_hits = capabilities.hits
    assert guarantee_module.guarantee(scenario) == computed and store.hits == hits + 1
    read = arm_limits(scenario).joints.along_the_way()
    assert capabilities.hits == capability_hits + 1
    assert read.scale == capability.scale and read.joint == capability.joint and read.poses == capability.poses
    assert read.reason == capability.reason and np.array_equal(read.where, capability.where)
    assert all(np.array_equal(a, b) for a, b in zip(read.region, capability.region))
    # The filter made from it reads its yaw band: an entry without it would let the object turn anywhere.
    assert read.yaw_band == capability.yaw_band and read.yaw_band is not None and read.at_start == capability.at_start
    moved = load_scenario(shipped_scenario("fig4_wall_unknown_to_human"), **{"robot.arm": "dynamic"})
    moved.obstacles[0].center = [moved.obstacles[0].center[0] + 1e-3] + list(moved.obstacles[0].center[1:])
    misses = store.misses
    guarantee_module.guarantee(moved)
    assert store.misses == misses + 1


def test_a_second_check_reads_the_guarantee_from_disk(tmp_path):
    """Two `cotransport check` processes on one cache folder: the first
    writes the entries, the second prints the same and rewrites none."""
    env = {**os.environ, cache.ENVIRONMENT: str(tmp_path), "OPENBLAS_NUM_THREADS": "1"}
    command = [sys.executable, "-m", "cotransport.cli", "check", "default", "--set", "robot.arm=dynamic"]
    first = subprocess.run(command, env=env, capture_output=True, text=True)
    entries = sorted(tmp_path.rglob("*.json"))
    assert {p.parent.name for p in entries} == {"guarantee", "capability"}
    written = {p: p.stat().st_mtime_ns for p in entries}
    second = subprocess.run(command, env=env, capture_output=True, text=True)
    assert first.returncode == second.returncode == 1  # the UR5e does not cover the default U^h
    assert first.stdout == second.stdout and json.loads(first.stdout.splitlines()[0])["scale"] > 0
    assert {p: p.stat().st_mtime_ns for p in sorted(tmp_path.rglob("*.json"))} == written
