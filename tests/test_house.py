"""The package's structure (issue 22): no import cycles between pipeline's modules, and no
``_private`` name of one module used by another or by the tests."""
import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "pipeline"


def _key(path: Path) -> str:
    """A module's dotted name under pipeline (``core.biped``; a package's ``__init__`` is the package)."""
    parts = path.relative_to(PACKAGE).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts) or "__init__"


def _modules() -> dict:
    return {_key(p): ast.parse(p.read_text(), str(p)) for p in PACKAGE.rglob("*.py")}


def _bound(tree: ast.Module, modules) -> dict:
    """Local name -> the package module it is bound to, for every import of one (at a module's
    top or inside a function): ``from pipeline.core import biped as bp`` binds bp to core.biped."""
    out = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and (node.module or "").split(".")[0] == "pipeline":
            base = node.module.removeprefix("pipeline").lstrip(".")
            for a in node.names:
                name = f"{base}.{a.name}".lstrip(".")
                out[a.asname or a.name] = name if name in modules else base
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.startswith("pipeline.") and a.asname:
                    out[a.asname] = a.name.removeprefix("pipeline.")
    return out


def _imports(tree: ast.Module, modules) -> set:
    """The package's modules a module imports."""
    return {m for m in _bound(tree, modules).values() if m in modules}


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


def _private_uses(tree: ast.Module, modules, own: str | None) -> set:
    """(module, name) of every ``module._name`` or ``from pipeline.module import _name`` of another module."""
    bound = _bound(tree, modules)
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in bound \
                and bound[node.value.id] != own and node.attr.startswith("_") and not node.attr.startswith("__"):
            out.add((bound[node.value.id], node.attr))
        if isinstance(node, ast.ImportFrom) and (node.module or "").split(".")[0] == "pipeline":
            base = node.module.removeprefix("pipeline").lstrip(".")
            if base != own:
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
        if p.name == "test_house.py":
            continue
        used |= {(p.name, *u) for u in _private_uses(ast.parse(p.read_text(), str(p)), names, None)}
    assert used == set()


def test_the_private_name_finder_finds_one():
    tree = ast.parse("from pipeline import report\nfrom pipeline.stages.kinematics import _tables\nx = report._fmt(1)\n")
    assert _private_uses(tree, {"report", "stages.kinematics"}, None) == {("report", "_fmt"),
                                                                        ("stages.kinematics", "_tables")}


STAGE_MODULES = ("ingest", "fit", "kinematics", "gait", "dynamics", "stabilize", "synthesize", "retarget", "simulate",
                 "export")


def test_every_stage_declares_what_tables_toml_says_it_writes():
    """Each stage module's STAGE names exactly the tables whose contract (schema/tables.toml)
    names that stage among their writers, and reads only tables that have a contract: the
    contracts cannot drift from the code again (retarget's pelvis_pose and stability once did)."""
    import importlib
    import tomllib
    contracts = tomllib.loads((ROOT / "schema" / "tables.toml").read_text())
    writers = {}
    for table, c in contracts.items():
        if isinstance(c, dict) and "stage" in c:
            for stage in c["stage"].split(","):
                writers.setdefault(stage.strip(), set()).add(table)
    found = [p.stem for p in (PACKAGE / "stages").glob("*.py") if "STAGE = Stage(" in p.read_text()]
    assert sorted(found) == sorted(STAGE_MODULES)
    for name in STAGE_MODULES:
        stage = importlib.import_module(f"pipeline.stages.{name}").STAGE
        assert stage.name == name
        assert set(stage.writes) == writers[name], name
        assert len(set(stage.writes)) == len(stage.writes) and set(stage.reads) <= set(contracts), name


def test_imports_run_only_downward():
    """The layers contract of pyproject.toml ([tool.importlinter]): cli > report > stages > store >
    sim > core > body > io, each importing only the layers below it."""
    import subprocess
    import sys
    lint = Path(sys.executable).with_name("lint-imports")
    done = subprocess.run([str(lint), "--no-cache"], cwd=ROOT, capture_output=True, text=True)
    assert done.returncode == 0, done.stdout[-3000:]
    assert "1 kept, 0 broken" in done.stdout


def test_every_module_is_in_a_layer():
    """Only the command line sits at the package's top; every other module is in a layer."""
    top = sorted(p.name for p in PACKAGE.glob("*.py"))
    assert top == ["__init__.py", "__main__.py", "cli.py"]


# a name that several modules define with one meaning: a stage's run, one capture's analysis, a
# file's builder, loader or Markdown, a table of rows, a unit's refresh, joint_angles rows, a
# support polygon
SHARED_MEANINGS = {"run", "analyse", "build", "load", "markdown", "names", "table", "refresh", "angle_rows",
                   "support"}


def test_one_meaning_per_public_name():
    """A public function or class name is defined in one module only (or is one of the names
    above, with one meaning wherever it is defined)."""
    where = {}
    for p in sorted(PACKAGE.rglob("*.py")):
        for node in ast.parse(p.read_text()).body:
            if isinstance(node, (ast.FunctionDef, ast.ClassDef)) and not node.name.startswith("_"):
                where.setdefault(node.name, []).append(_key(p))
    twice = {name: mods for name, mods in where.items() if len(mods) > 1 and name not in SHARED_MEANINGS}
    assert twice == {}


def test_core_docstrings_document_every_parameter_and_return():
    """numpydoc's checks of pyproject's [tool.numpydoc_validation] (GL08, PR01, PR02, RT01) on
    every module of core/: each public function and class documents each parameter (type, shape,
    unit) and what it returns."""
    import subprocess
    import sys
    files = sorted(str(p.relative_to(ROOT)) for p in (PACKAGE / "core").glob("*.py"))
    done = subprocess.run([sys.executable, "-m", "numpydoc", "lint", "--config", str(ROOT), *files], cwd=ROOT,
                          capture_output=True, text=True)
    assert done.returncode == 0 and not done.stdout.strip(), done.stdout[-3000:]


def test_table_paths_are_spelled_only_in_the_store():
    """Where a table's files lie (DERIVED/tables/<table>/...) is store's to say: no other module
    builds the path itself."""
    spelled = [str(p.relative_to(ROOT)) for p in PACKAGE.rglob("*.py")
               if p != PACKAGE / "store" / "__init__.py" and '"tables" /' in p.read_text()]
    assert spelled == []
