"""Every console script of pyproject.toml in the runtime-only install (``pip install -e .``):
``--help`` works, and a script that needs the training extra says so in its help and, run
without it, ends with one line naming the extra and exit code 2, no traceback.

The runtime-only install is played in a subprocess where the extra's modules cannot be
imported (``None`` in ``sys.modules``, as for a package that is not installed); the list of
scripts and the extra's packages are read from pyproject.toml, so a new script is covered.
"""

from __future__ import annotations

import re
import subprocess
import sys
import tomllib

import pytest

from sitl_support import ROOT

PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())
SCRIPTS = PYPROJECT["project"]["scripts"]
TRAIN_EXTRA = [re.split(r"[<>=!~ ;\[]", req, maxsplit=1)[0]
               for req in PYPROJECT["project"]["optional-dependencies"]["train"]]
"""The import names of the training extra's packages (each distribution imports under its own name)."""
CORE = {re.split(r"[<>=!~ ;\[]", req, maxsplit=1)[0] for req in PYPROJECT["project"]["dependencies"]}
BLOCKED = [m for m in TRAIN_EXTRA if m not in CORE]
INSTALL = "pip install -e '.[train]'"
RUNS = {
    "usv-train": ["goal"],
    "usv-eval": ["goal"],
    "usv-select": ["runs/goal"],
    "usv-distill": [],
    "usv-export": [],
}
"""Arguments a script that needs the extra parses without complaint."""


def without_extra(entry: str, *args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    """Run the console script ``entry`` (``module:function``) with ``args`` where the training
    extra cannot be imported."""
    module, func = entry.split(":")
    prelude = (f"import sys\nfor m in {BLOCKED!r}:\n    sys.modules[m] = None\n"
               f"sys.argv = [{entry!r}, *{list(args)!r}]\n"
               f"import importlib\nsys.exit(getattr(importlib.import_module({module!r}), {func!r})())\n")
    return subprocess.run([sys.executable, "-c", prelude], capture_output=True, text=True, cwd=ROOT, timeout=timeout)


def test_the_blocker_blocks():
    """The prelude makes each module of the extra unimportable (else the tests below prove nothing)."""
    from training import extra
    assert {"torch", "gymnasium"} <= set(BLOCKED) and set(extra.MODULES) == set(BLOCKED)   # what the message names
    for m in BLOCKED:
        proc = subprocess.run([sys.executable, "-c", f"import sys\nsys.modules[{m!r}] = None\nimport {m}"],
                              capture_output=True, text=True, timeout=60)
        assert proc.returncode == 1 and "ModuleNotFoundError" in proc.stderr, (m, proc.stderr)


@pytest.mark.parametrize("script", sorted(SCRIPTS))
def test_help_works_without_the_training_extra(script):
    proc = without_extra(SCRIPTS[script], "--help")
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("usage: ") and "Traceback" not in proc.stderr + proc.stdout, proc.stderr
    if script in RUNS:   # a script that needs the extra says so where --help is read
        assert INSTALL in " ".join(proc.stdout.split()), proc.stdout


@pytest.mark.parametrize("script", sorted(SCRIPTS))
def test_a_script_that_needs_the_extra_names_it_and_exits_2(script):
    """Every script whose help names the extra is run (a new one must be added to RUNS); the
    others are runtime scripts, whose help above needed no extra."""
    helps = INSTALL in " ".join(without_extra(SCRIPTS[script], "--help").stdout.split())
    assert helps == (script in RUNS), f"{script}: add it to RUNS with arguments it parses"
    if not helps:
        return
    proc = without_extra(SCRIPTS[script], *RUNS[script])
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1 and proc.stdout == "", proc.stderr
    assert lines[0].startswith(f"{script}: needs the training extra (") and lines[0].endswith(INSTALL), lines[0]
    assert "torch" in lines[0] and "Traceback" not in proc.stderr


def test_the_light_copies_of_heavy_constants_agree():
    """What the command lines know without torch equals what the modules that need it define."""
    pytest.importorskip("torch")
    from export import metadata, parity, to_onnx
    from runtime import policy
    from training.evaluate import cli, evaluators
    assert to_onnx.OPSET_DEFAULT == metadata.DEFAULT_OPSET
    assert policy.MODULES == parity.MODULES
    assert tuple(evaluators.EVALUATORS) == cli.MODULES
