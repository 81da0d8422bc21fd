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
