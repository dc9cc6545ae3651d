"""The deployable runtime stays light: no torch, gymnasium, sitl or training behind it."""

import ast
import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
FORBIDDEN = {"torch", "gymnasium", "sitl", "training", "export", "matplotlib"}


def imported_modules(path):
    tree = ast.parse(path.read_text(), filename=str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            yield from (a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            yield node.module.split(".")[0]


def test_runtime_sources_import_nothing_forbidden():
    offenders = {(p.name, m) for p in (ROOT / "runtime").rglob("*.py") for m in imported_modules(p) if m in FORBIDDEN}
    assert not offenders


def test_runtime_imports_with_torch_unavailable():
    modules = sorted(p.stem for p in (ROOT / "runtime").glob("*.py") if p.stem != "__init__")
    code = ("import sys\n"
            "for m in ('torch', 'gymnasium', 'sitl', 'training'): sys.modules[m] = None\n"
            + "".join(f"import runtime.{m}\n" for m in modules))
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT)
