"""The results file of ``usv-eval``: JSON-safe values, and an earlier file at the default
path kept under its time stamp."""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np


DEFAULT_RESULTS = Path("out/eval/results.json")
"""Where ``usv-eval`` writes its results without ``--json``; an earlier file there is kept."""


def json_safe(x):
    """``x`` with numpy scalars as Python numbers, non-finite floats as None and paths as strings."""
    if isinstance(x, dict):
        return {k: json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [json_safe(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return None if not math.isfinite(float(x)) else float(x)
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    if isinstance(x, Path):
        return str(x)
    return x


def keep_earlier_results(path: Path) -> Path | None:
    """Rename an earlier results file at ``path`` to ``<stem>.<its UTC mtime>.json``; the new name."""
    if not path.exists():
        return None
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime(path.stat().st_mtime))
    kept = path.with_name(f"{path.stem}.{stamp}{path.suffix}")
    n = 1
    while kept.exists():
        kept, n = path.with_name(f"{path.stem}.{stamp}-{n}{path.suffix}"), n + 1
    path.replace(kept)
    return kept
