"""The package's shape: systems/ stands alone, and modules share only public names."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
MODULES = sorted(p for folder in ("systems", "diagrams", "studies", "cotransport") for p in (ROOT / folder).rglob("*.py"))


def _imports(path):
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module:
            yield node.module, [alias.name for alias in node.names]
        elif isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, []


@pytest.mark.parametrize("path", [p for p in MODULES if "systems" in p.parts], ids=lambda p: p.stem)
def test_systems_import_nothing_from_diagrams(path):
    for module, _ in _imports(path):
        assert not module.startswith(("cotransport.diagrams", "cotransport.studies")), f"{path.name}: {module}"


@pytest.mark.parametrize("path", MODULES, ids=lambda p: f"{p.parent.name}/{p.stem}")
def test_no_private_name_is_imported_across_modules(path):
    for module, names in _imports(path):
        if module.startswith("cotransport"):
            private = [n for n in names if n.startswith("_")]
            assert not private, f"{path.name} imports {private} from {module}"
