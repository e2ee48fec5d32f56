"""The architecture the folders show, checked from the source (ast, nothing imported):

- **layering**: the packages of ``autopilot`` in order, foundations first (``units``, ``geo``,
  ``state``, ``scenario``, ``ports``), then ``mavlink``, ``navigation``, ``formation``,
  ``vessel``, ``ground``, ``cli``; a module imports only its own package and the packages before
  it, except the edges listed (and justified) in :data:`ALLOWED_UPWARD`; the ground side never
  imports the vessel's internals; only the command line imports the simulator (to run it);
- **the simulator** (``sim``) uses only the wire (``autopilot.mavlink``), the foundations, the
  chart and the formation's slot geometry;
- **sizes**: no module of ``autopilot`` over :data:`MODULE_MAX_LINES` lines, no class over
  :data:`CLASS_MAX_LINES`;
- every package says what it owns (a docstring in its ``__init__.py``).

Imports inside functions and under ``TYPE_CHECKING`` count: a deferred or type-only import is
still a dependency.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
AUTOPILOT = ROOT / "autopilot"
SIM = ROOT / "sim"

#: The layers of ``autopilot``, bottom to top: a module may import its own layer and those before it.
LAYERS = ("units", "geo", "state", "scenario_limits", "scenario_table", "scenario", "ports", "mavlink", "navigation",
          "formation", "vessel", "ground", "cli")
#: ``autopilot/__init__.py`` (the version, no imports) is a foundation; ``python -m autopilot`` is the CLI.
TOP_LEVEL = {"autopilot": "units", "autopilot.__main__": "cli"}

#: Imports against the order that are allowed, (importing module, imported module) -> why.
ALLOWED_UPWARD = {
    # A scenario's world is a chart: loading a scenario checks every start, waypoint and obstacle
    # against it, so the typed configuration holds a Chart. The chart is plain data over numpy
    # and imports only the foundations (test_the_chart_imports_only_foundations), so this edge
    # makes no cycle: the chart is, in effect, a foundation kept with the navigation it serves.
    ("autopilot.scenario", "autopilot.navigation.chart"): "the scenario's world is a chart",
}
#: Imports that the order allows but the architecture does not: (package, package) -> why.
FORBIDDEN = {
    ("ground", "vessel"): "the ground side talks to vessels over MAVLink, never through their internals",
}

#: What ``sim`` may import of ``autopilot``: module names, or prefixes ending in "." for packages.
SIM_ALLOWED = ("autopilot.mavlink.", "autopilot.state", "autopilot.units", "autopilot.geo", "autopilot.scenario",
               "autopilot.ports", "autopilot.navigation.chart", "autopilot.formation.slots",
               "autopilot.formation.safe_water")
#: The one module of ``sim`` that links more: the in-process fleet (sim/inprocess.py) puts every
#: vessel's real core (autopilot.vessel.core) and the ground station's part of ``fleetpilot run``
#: (autopilot.ground.*) where the processes would be, in one process, for tests and sweeps. It is a
#: composition root, not part of the simulator the vessels talk to; nothing in autopilot imports it.
SIM_COMPOSITION_ROOTS = {"sim/inprocess.py"}

MODULE_MAX_LINES = 500
CLASS_MAX_LINES = 300



def _modules(root: Path) -> list[Path]:
    return sorted(p for p in root.rglob("*.py") if "__pycache__" not in p.parts)


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _imports(path: Path) -> list[tuple[int, str]]:
    """(line, module) of every absolute import of the project in ``path``, wherever it is."""
    out = []
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            assert node.level == 0, f"{path}:{node.lineno}: relative import"
            if node.module:
                out.append((node.lineno, node.module))
    return [(line, m) for line, m in out if m.split(".")[0] in ("autopilot", "sim")]


def _layer(module: str) -> str:
    if module in TOP_LEVEL:
        return TOP_LEVEL[module]
    layer = module.split(".")[1]
    assert layer in LAYERS, f"{module}: not in a layer of LAYERS"
    return layer


def test_every_module_is_in_a_layer():
    for path in _modules(AUTOPILOT):
        _layer(_module_name(path))


def test_nothing_imports_upward():
    problems = []
    for path in _modules(AUTOPILOT):
        source = _module_name(path)
        here = _layer(source)
        for line, imported in _imports(path):
            if imported.split(".")[0] == "sim":
                if here != "cli":  # the command line runs the simulator (fleetpilot sim); nothing else may
                    problems.append(f"{path.relative_to(ROOT)}:{line}: imports the simulator ({imported})")
                continue
            there = _layer(imported) if imported != "autopilot" else "units"
            if LAYERS.index(there) > LAYERS.index(here) and (source, imported) not in ALLOWED_UPWARD:
                problems.append(f"{path.relative_to(ROOT)}:{line}: {here} imports {imported} ({there} is above it)")
            if (here, there) in FORBIDDEN:
                problems.append(f"{path.relative_to(ROOT)}:{line}: {here} imports {imported}: "
                                f"{FORBIDDEN[(here, there)]}")
    assert not problems, "\n".join(problems)


def test_the_allowed_upward_edges_still_exist():
    """An exception that is no longer needed is taken out of ALLOWED_UPWARD (so it cannot return)."""
    edges = {(_module_name(p), m) for p in _modules(AUTOPILOT) for _, m in _imports(p)}
    assert set(ALLOWED_UPWARD) <= edges, set(ALLOWED_UPWARD) - edges


def test_the_chart_imports_only_foundations():
    foundations = LAYERS[:LAYERS.index("mavlink")]
    imported = [m for _, m in _imports(AUTOPILOT / "navigation" / "chart.py")]
    assert all(_layer(m) in foundations for m in imported), imported


def test_the_simulator_uses_only_the_wire_the_foundations_the_chart_and_the_slots():
    problems = []
    for path in _modules(SIM):
        rel = path.relative_to(ROOT).as_posix()
        if rel in SIM_COMPOSITION_ROOTS:
            continue
        for line, imported in _imports(path):
            if imported.startswith("sim"):
                continue
            if not any(imported == a or (a.endswith(".") and imported.startswith(a)) or imported == a.rstrip(".")
                       for a in SIM_ALLOWED):
                problems.append(f"{rel}:{line}: imports {imported}")
    assert not problems, "\n".join(problems)


def _sizes() -> list[tuple[str, str, int, int]]:
    """(path, what, lines, limit) of every module and class of autopilot/."""
    out = []
    for path in _modules(AUTOPILOT):
        rel = path.relative_to(ROOT).as_posix()
        text = path.read_text()
        out.append((rel, "module", text.count("\n"), MODULE_MAX_LINES))
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, ast.ClassDef):
                out.append((rel, f"class {node.name}", node.end_lineno - node.lineno + 1, CLASS_MAX_LINES))
    return out


def test_no_module_or_class_is_too_long():
    over = [f"{rel}: {what} has {n} lines (limit {limit})" for rel, what, n, limit in _sizes()
            if n > limit]
    assert not over, "\n".join(over)


def test_every_package_says_what_it_owns():
    for init in sorted([*AUTOPILOT.rglob("__init__.py"), *SIM.rglob("__init__.py")]):
        doc = ast.get_docstring(ast.parse(init.read_text()))
        assert doc and len(doc) > 40, f"{init.relative_to(ROOT)}: no docstring saying what the package owns"
