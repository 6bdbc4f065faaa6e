"""The module graph of torchins: every module imports on its own, and the imports that run when a module is
imported (those at module level, class bodies included, not those inside functions) form no cycle."""
import ast
import pathlib
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parent.parent / "torchins"


def module_names() -> dict:
    """Module name -> source file of every module of the package."""
    out = {}
    for p in sorted(ROOT.rglob("*.py")):
        parts = p.relative_to(ROOT.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = p
    return out


def _type_checking_only(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _module_level(tree: ast.Module):
    """The import statements executed when the module is imported (module level, in if/try blocks and class
    bodies; not in function bodies nor under `if TYPE_CHECKING:`)."""
    todo = list(tree.body)
    while todo:
        node = todo.pop()
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            yield node
        elif isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
            continue
        elif isinstance(node, ast.If) and _type_checking_only(node.test):
            todo.extend(node.orelse)  # `if TYPE_CHECKING:` imports are for type checkers; they never run
        else:
            todo.extend(ast.iter_child_nodes(node))


def imports_of(name: str, path: pathlib.Path, modules: dict) -> set:
    """The torchins modules that importing `name` imports first: the imported modules and, for a module in a
    package other than `name`'s own, that package's __init__ too."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    targets = set()
    for node in _module_level(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets |= {a.name for a in node.names if a.name.startswith("torchins")}
            continue
        if node.level == 0:
            if not (node.module or "").startswith("torchins"):
                continue
            base = node.module
        else:
            up = package.split(".")
            base = ".".join(up[:len(up) - node.level + 1] + ([node.module] if node.module else []))
        targets.add(base)
        targets |= {f"{base}.{a.name}" for a in node.names if f"{base}.{a.name}" in modules}
    out = set()
    for t in targets:
        parts = t.split(".")
        for i in range(1, len(parts) + 1):  # a module's packages run before it
            m = ".".join(parts[:i])
            if m in modules and m != name and not name.startswith(m + "."):
                out.add(m)
    return out


def find_cycle(graph: dict) -> list | None:
    """A cycle [a, b, ..., a] of `graph` (node -> successors), or None."""
    state, stack = {}, []

    def visit(n):
        state[n] = 1
        stack.append(n)
        for m in sorted(graph.get(n, ())):
            if state.get(m) == 1:
                return stack[stack.index(m):] + [m]
            if m not in state:
                found = visit(m)
                if found:
                    return found
        stack.pop()
        state[n] = 2
        return None

    for n in sorted(graph):
        if n not in state:
            found = visit(n)
            if found:
                return found
    return None


def test_cycle_finder_finds_cycles_and_only_cycles():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": set()}) is None
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b", "c"}, "b": {"c"}, "c": set(), "d": {"d"}}) == ["d", "d"]


def test_relative_imports_resolve_to_modules_and_their_packages():
    modules = module_names()
    run = imports_of("torchins.study.run", modules["torchins.study.run"], modules)
    # `from ..scenario import ...`, `from .runner import ...`; its own package is not an import of it
    assert {"torchins.scenario", "torchins.study.runner", "torchins.config"} <= run and "torchins.study" not in run
    # importing torchins.scenario.build runs the package torchins.aiding (`from ..aiding import GNSS`)
    build = imports_of("torchins.scenario.build", modules["torchins.scenario.build"], modules)
    assert {"torchins.aiding", "torchins.scenario.digest"} <= build and "torchins.scenario" not in build


def test_the_module_graph_has_no_cycle():
    modules = module_names()
    graph = {name: imports_of(name, path, modules) for name, path in modules.items()}
    cycle = find_cycle(graph)
    assert cycle is None, " -> ".join(cycle)


def test_scenario_and_study_do_not_import_each_other_both_ways():
    modules = module_names()
    scenario = {m for m in modules if m == "torchins.scenario" or m.startswith("torchins.scenario.")}
    for m in scenario:
        assert not any(t.startswith("torchins.study") for t in imports_of(m, modules[m], modules)), m


@pytest.mark.parametrize("first", ["torchins.scenario.build", "torchins.study.pipeline", "torchins.cli"])
def test_every_module_imports_in_a_fresh_interpreter(first):
    """`first` imported first, then every other module: no import order fails."""
    names = [first] + [m for m in module_names() if m not in (first, "torchins.__main__")]  # that one runs the CLI
    code = "import importlib, sys\nfor m in sys.argv[1:]:\n    importlib.import_module(m)\n"
    r = subprocess.run([sys.executable, "-c", code, *names], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]


def _module_caches(path: pathlib.Path) -> list:
    """Module-level state that a cache starts as: names bound to an empty dict, list or set, and functions
    decorated with functools' caches."""
    out = []
    for node in ast.parse(path.read_text(), str(path)).body:
        if isinstance(node, (ast.Assign, ast.AnnAssign)) and node.value is not None:
            v = node.value
            literal = isinstance(v, (ast.Dict, ast.List, ast.Set)) and not getattr(v, "keys", getattr(v, "elts", None))
            call = (isinstance(v, ast.Call) and isinstance(v.func, ast.Name) and v.func.id in ("dict", "list", "set")
                    and not v.args and not v.keywords)
            empty = literal or call
            if empty:
                targets = node.targets if isinstance(node, ast.Assign) else [node.target]
                out += [ast.unparse(t) for t in targets]
        elif isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            out += [node.name for d in node.decorator_list if "cache" in ast.unparse(d)]
    return out


def test_the_cache_finder_finds_module_level_caches(tmp_path):
    p = tmp_path / "m.py"
    p.write_text("import functools\nA = {}\nB: dict = {}\nC = {'x': 1}\nD = dict()\nE = []\n"
                 "@functools.lru_cache(maxsize=1)\ndef f():\n    local = {}\n    return local\n")
    assert _module_caches(p) == ["A", "B", "D", "E", "f"]


def test_scenario_and_study_keep_no_module_level_caches():
    """Caches are held by objects (ScenarioCache, CalibrationCache, CellRunner, Store), not by the modules."""
    modules = module_names()
    mine = [m for m in modules if m.split(".")[1:2] in (["scenario"], ["study"], ["datafiles"], ["recording_pool"],
                                                        ["cli"])]
    assert len(mine) > 15
    found = {m: _module_caches(modules[m]) for m in mine}
    assert not any(found.values()), {m: c for m, c in found.items() if c}
