"""Encounters with traffic, side by side: avoidance on radar target tracks against the range
trigger, on the whole scenario library in closed loop (model figures). The evaluation is
:mod:`sitl.encounter_evaluation`, the same as ``usv-eval encounters``; see its docstring for what
is judged and how.

    python bench/bench_encounters.py [--cases NAME,...] [--triggers range,tracks] [--avoid-mirror]
                                     [--json out/encounters.json]
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sitl.encounter_evaluation import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main(prog="bench_encounters.py"))
