"""The training extra (``pip install -e '.[train]'``: torch, gymnasium, matplotlib, tqdm, onnx)
that ``usv-train``, ``usv-eval``, ``usv-select``, ``usv-distill`` and ``usv-export`` need.

Their ``--help`` and argument errors work without it (they import the heavy modules only after
parsing); run without it, each ends with one line naming the extra and exit code 2
(:func:`require`). Nothing here imports a module of the extra."""

from __future__ import annotations

import importlib.util
import sys

EXTRA = "train"
INSTALL = "pip install -e '.[train]'"
MODULES = ("torch", "gymnasium", "matplotlib", "tqdm", "onnx")
"""The import names of the extra's packages (pyproject.toml, ``[project.optional-dependencies] train``)."""
EXIT_MISSING = 2
HELP = f"Needs the training extra ({', '.join(MODULES)}): {INSTALL}."
"""For the epilog of each of these command lines."""


def _absent(name: str) -> bool:
    try:
        return importlib.util.find_spec(name) is None
    except (ImportError, ValueError):   # a broken install, or None in sys.modules
        return True


def missing(modules=MODULES) -> list[str]:
    """The modules of the extra that cannot be imported (found without importing them)."""
    return [m for m in modules if _absent(m)]


def message(prog: str, absent: list[str]) -> str:
    return (f"{prog}: needs the training extra ({', '.join(absent)} not installed): {INSTALL}")


def require(prog: str, modules=MODULES) -> None:
    """Return when the extra is installed; otherwise print one line naming it to stderr and exit
    with :data:`EXIT_MISSING`. Call it after parsing the arguments, before importing torch & co."""
    absent = missing(modules)
    if absent:
        print(message(prog, absent), file=sys.stderr)
        raise SystemExit(EXIT_MISSING)


def tolerate(error: ModuleNotFoundError) -> None:
    """For a command line's guarded import of the extra (``except ModuleNotFoundError as e:
    tolerate(e)``): re-raise unless the module missing is one of the extra's, whose absence its
    ``main`` reports through :func:`require`."""
    if (error.name or "").split(".")[0] not in MODULES:
        raise error
