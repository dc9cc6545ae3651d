"""Where the command-line tools look for a module's checkpoint when none is named.

``usv-train <module>`` writes ``runs/<module>/checkpoint.pt``; a fresh clone has none, but
ships the checkpoints of the exported policies under ``models/checkpoints/<module>/``. A
tool that needs a checkpoint takes the run's when there is one and the shipped one
otherwise, and says which (docs/interfaces.md, CLI).
"""

from __future__ import annotations

from pathlib import Path

RUNS_DIR = Path("runs")
"""Where ``usv-train`` writes its runs (relative to the working directory)."""
SHIPPED_CHECKPOINTS = Path(__file__).resolve().parents[1] / "models" / "checkpoints"
"""The checkpoints the shipped ONNX policies were exported from (``<module>/checkpoint.pt``)."""


def shown(path: Path) -> Path:
    """``path`` relative to the working directory when it lies below it (for messages)."""
    try:
        return path.resolve().relative_to(Path.cwd().resolve())
    except ValueError:
        return path


def checkpoint_candidates(module: str) -> list[Path]:
    """The checkpoints a tool tries for ``module``, in order: the run's, then the shipped one."""
    return [RUNS_DIR / module / "checkpoint.pt", shown(SHIPPED_CHECKPOINTS / module / "checkpoint.pt")]


def default_checkpoint(module: str) -> Path | None:
    """The first of :func:`checkpoint_candidates` that exists (None: neither)."""
    return next((p for p in checkpoint_candidates(module) if p.is_file()), None)


def missing_checkpoint_message(module: str) -> str:
    """Names every path tried for ``module``."""
    tried = " nor ".join(str(p) for p in checkpoint_candidates(module))
    return f"{module}: {tried} (train one with usv-train {module}, or name a checkpoint)"
