"""The layout shows the architecture, and a change that blurs it fails here.

Limits (chosen so that a module reads in one sitting and a function on one screen):

* no import cycle between the project's modules, counting imports inside functions too (a
  module's imports of its own enclosing package are not edges);
* imports go one way between packages: ``training -> sitl -> runtime`` and ``export -> training -> sitl``
  (``runtime`` imports no other package of the project; ``sitl`` no ``training``/``export``);
* in ``runtime/``, ``sitl/``, ``training/`` and ``export/``: no module over
  :data:`MAX_MODULE_LINES` lines and no function over :data:`MAX_FUNCTION_LINES` lines.
"""

import ast
import pathlib

ROOT = pathlib.Path(__file__).resolve().parents[1]
PACKAGES = ("runtime", "sitl", "training", "export")
MAX_MODULE_LINES = 500
MAX_FUNCTION_LINES = 80
ALLOWED = {"runtime": set(), "sitl": {"runtime"}, "training": {"runtime", "sitl"}, "export": {"runtime", "sitl", "training"}}


def sources():
    for pkg in PACKAGES:
        yield from sorted((ROOT / pkg).rglob("*.py"))


def module_name(path: pathlib.Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports_of(path: pathlib.Path, known: set[str]) -> set[str]:
    """The project modules ``path`` imports (``from a.b import c`` counts a.b.c when that is a module)."""
    tree, me, out = ast.parse(path.read_text(), filename=str(path)), module_name(path), set()
    package = me if path.name == "__init__.py" else me.rpartition(".")[0]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(anchor + ([node.module] if node.module else []))
            out.add(base)
            out |= {f"{base}.{a.name}" for a in node.names}
    # a module's own enclosing packages are not counted: ``from pkg import sibling`` inside pkg
    # runs pkg/__init__ first, which Python allows and which re-exports its submodules
    return {m for m in out if m in known and m != me and not me.startswith(m + ".")}


def import_graph() -> dict[str, set[str]]:
    paths = list(sources())
    known = {module_name(p) for p in paths}
    return {module_name(p): imports_of(p, known) for p in paths}


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m):
        state[m] = 1
        stack.append(m)
        for n in sorted(graph.get(m, ())):
            if state.get(n) == 1:
                return stack[stack.index(n):] + [n]
            if n not in state and (found := visit(n)):
                return found
        stack.pop()
        state[m] = 2
        return None

    for m in sorted(graph):
        if m not in state and (found := visit(m)):
            return found
    return None


def test_the_cycle_finder_finds_a_planted_cycle():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": set()}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None


def test_no_import_cycles():
    assert find_cycle(import_graph()) is None


def test_imports_go_one_way_between_packages():
    wrong = sorted((m, n) for m, deps in import_graph().items() for n in deps
                   if n.split(".")[0] != m.split(".")[0] and n.split(".")[0] not in ALLOWED[m.split(".")[0]])
    assert not wrong


def test_modules_and_functions_stay_short():
    long_modules, long_functions = [], []
    for path in sources():
        text = path.read_text()
        rel = path.relative_to(ROOT)
        if len(text.splitlines()) > MAX_MODULE_LINES:
            long_modules.append(f"{rel}: {len(text.splitlines())} lines")
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = node.end_lineno - node.lineno + 1
                if n > MAX_FUNCTION_LINES:
                    long_functions.append(f"{rel}:{node.lineno} {node.name}: {n} lines")
    assert not long_modules and not long_functions, long_modules + long_functions
