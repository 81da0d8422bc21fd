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


def _port_table():
    """The rows of docs/architecture.md's table of systems: (system, built
    for, input port names, output port names)."""
    import re
    text = (ROOT / "docs" / "architecture.md").read_text()
    table = text[text.index("| system | built for | input ports | output ports |"):].split("\n\n")[0]
    for line in table.splitlines()[2:]:
        system, built_for, inputs, outputs = [cell.strip() for cell in line.strip("|").split("|")]
        names = (lambda cell: {m for m in re.findall(r"`([a-z_0-9]+)`", cell) if not m.isupper()})
        yield re.findall(r"`([a-z_0-9]+)`", system)[0], built_for, names(inputs), names(outputs)


@pytest.mark.parametrize("arm", ["kinematic", "dynamic"])
def test_the_documented_ports_are_those_of_the_built_diagram(arm):
    from cotransport.diagrams.builder import MakeCollaborativeTransportDiagram
    from cotransport.diagrams.scenario import load_scenario, shipped_scenario
    scenario = load_scenario(shipped_scenario("default"), check_reach=False, **{"robot.arm": arm})
    diagram = MakeCollaborativeTransportDiagram(scenario)
    checked = set()
    for system, built_for, inputs, outputs in _port_table():
        if "arm" in built_for and f"{arm} arm" not in built_for:
            continue
        block = diagram.GetSubsystemByName(system)
        actual_in = {block.get_input_port(i).get_name() for i in range(block.num_input_ports())}
        actual_out = {block.get_output_port(i).get_name() for i in range(block.num_output_ports())}
        assert (actual_in, actual_out) == (inputs, outputs), system
        checked.add(system)
    randoms = {"io_offsets", "human_noise", "sensor_noise", "sensor_dropout"}
    assert checked | randoms == {s.get_name() for s in diagram.GetSystems()}


PARTS = sorted(p.parent.name for p in (ROOT / "systems").glob("*/__init__.py"))


def _part(path):
    """The part of systems/ a module belongs to (None: a top-level module or outside systems/)."""
    parts = path.relative_to(ROOT).parts
    return parts[1] if parts[0] == "systems" and len(parts) > 2 else None


def test_systems_is_its_parts_and_a_few_modules():
    """Every folder of systems/ is a package, and beside them at most 8 modules."""
    folders = [p for p in (ROOT / "systems").iterdir() if p.is_dir() and any(p.glob("*.py"))]
    assert all((folder / "__init__.py").is_file() for folder in folders), folders
    assert {"model", "arm", "safety", "arbiter", "mpc", "humans"} <= set(PARTS)
    assert len(list((ROOT / "systems").glob("*.py"))) <= 8


@pytest.mark.parametrize("path", [p for p in MODULES if p.parts[-3:-1] != ("cotransport", "tests")
                                  and p.relative_to(ROOT).parts[0] in ("systems", "diagrams")],
                         ids=lambda p: f"{p.parent.name}/{p.stem}")
def test_a_part_is_reached_through_its_face(path):
    """Outside a part of systems/, modules import its __init__ (its face), never
    its modules (the compiled kernels among them)."""
    for module, names in _imports(path):
        bits = module.split(".")
        if bits[:2] == ["cotransport", "systems"] and len(bits) > 3 and bits[2] in PARTS:
            assert bits[2] == _part(path), f"{path.name} imports {module}"
        if module == "cotransport.systems":
            assert set(names) <= set(PARTS) | {"interfaces"}, f"{path.name} imports {names} from cotransport.systems"


@pytest.mark.parametrize("path", sorted((ROOT / "systems" / "arm").glob("*.py")), ids=lambda p: p.stem)
def test_the_arm_imports_nothing_from_the_safety_layer(path):
    """The arm is given its filter (interfaces.Filter); it knows no filter's insides."""
    for module, _ in _imports(path):
        assert not module.startswith("cotransport.systems.safety"), f"{path.name}: {module}"


def test_no_system_reads_a_log():
    """The log and the summary are the diagram's (diagrams/run.py, diagrams/metrics.py)."""
    readers = [p.relative_to(ROOT) for p in (ROOT / "systems").rglob("*.py") if "log[" in p.read_text()]
    assert not readers


def test_the_variant_interfaces_are_short():
    from cotransport.diagrams.variants import ARMS, SAFETY_FILTERS
    from cotransport.systems.interfaces import ArmVariant, SafetyFilterVariant

    def members(protocol):
        return {n for n in vars(protocol) if not n.startswith("_")} | set(protocol.__annotations__)
    assert set(SAFETY_FILTERS.interface) == members(SafetyFilterVariant) and len(SAFETY_FILTERS.interface) <= 6
    assert set(ARMS.interface) == members(ArmVariant)


def test_the_builder_does_not_branch_on_the_arm_or_its_filter():
    """The builder decides once: no test of the arm's kind, of its name, or of
    whether it runs a filter in its own loop (diagrams/ compares no arm's name)."""
    tree = ast.parse((ROOT / "diagrams" / "builder.py").read_text())
    build = next(n for n in tree.body if isinstance(n, ast.FunctionDef) and n.name == "MakeCollaborativeTransportDiagram")
    for node in ast.walk(build):
        if isinstance(node, (ast.If, ast.IfExp)):
            assert "arm" not in ast.unparse(node.test) and "safety" not in ast.unparse(node.test), ast.unparse(node)
    for path in (ROOT / "diagrams").glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Compare):
                text = ast.unparse(node)
                assert "arm.name" not in text and "isinstance" not in text, f"{path.name}: {text}"
