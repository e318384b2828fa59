"""The package's structure (issue 22): no import cycles between pipeline's modules, and no
``_private`` name of one module used by another or by the tests."""
import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "pipeline"


def _modules() -> dict:
    return {p.stem: ast.parse(p.read_text(), str(p)) for p in PACKAGE.glob("*.py")}


def _imports(tree: ast.Module, modules: dict) -> set:
    """The package's modules a module imports (at its top or inside a function)."""
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and (node.level == 1 or (node.module or "").startswith("pipeline")):
            base = (node.module or "").removeprefix("pipeline").lstrip(".").split(".")[0]
            out |= {base} if base else {a.name for a in node.names}
        elif isinstance(node, ast.Import):
            out |= {a.name.split(".")[1] for a in node.names if a.name.startswith("pipeline.")}
    return out & set(modules)


def _cycles(graph: dict) -> list:
    """The strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))
    for v in graph:
        if v not in index:
            visit(v)
    return out


def _private_uses(tree: ast.Module, modules: set, own: str | None) -> set:
    """(module, name) of every ``module._name`` or ``from .module import _name`` in a tree."""
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in modules \
                and node.value.id != own and node.attr.startswith("_") and not node.attr.startswith("__"):
            out.add((node.value.id, node.attr))
        if isinstance(node, ast.ImportFrom) and node.module:
            base = node.module.removeprefix("pipeline").lstrip(".").split(".")[0]
            if base in modules and base != own:
                out |= {(base, a.name) for a in node.names if a.name.startswith("_") and not a.name.startswith("__")}
    return out


def test_no_module_imports_itself_back():
    modules = _modules()
    graph = {name: _imports(tree, modules) - {name} for name, tree in modules.items()}
    assert _cycles(graph) == []


def test_the_cycle_finder_finds_a_cycle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_no_private_name_crosses_a_module():
    modules = _modules()
    names = set(modules)
    used = {(name, *u) for name, tree in modules.items() for u in _private_uses(tree, names, name)}
    for p in sorted((ROOT / "tests").glob("*.py")) + sorted((ROOT / "bench").glob("*.py")):
        used |= {(p.name, *u) for u in _private_uses(ast.parse(p.read_text(), str(p)), names, None)}
    assert used == set()


def test_the_private_name_finder_finds_one():
    tree = ast.parse("from pipeline import report\nfrom .kinematics import _tables\nx = report._fmt(1)\n")
    assert _private_uses(tree, {"report", "kinematics"}, None) == {("report", "_fmt"), ("kinematics", "_tables")}


def test_every_table_a_stage_declares_names_that_stage_in_its_contract():
    """A stage's declared tables (its module's TABLES) each name the stage among their writers
    in schema/tables.toml (retarget's pelvis_pose and stability once did not)."""
    import tomllib

    from pipeline import dynamics, kinematics, retarget, retime
    contracts = tomllib.loads((ROOT / "schema" / "tables.toml").read_text())
    declared = {"kinematics": kinematics.TABLES, "dynamics": dynamics.TABLES, "stabilize": retime.TABLES,
                "retarget": retarget.TABLES}
    missing = {(stage, t) for stage, tables in declared.items() for t in tables
               if stage not in {w.strip() for w in contracts[t]["stage"].split(",")}}
    assert missing == set()
