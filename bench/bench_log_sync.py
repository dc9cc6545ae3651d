"""What putting the log on the disk costs: a tick record written and flushed to the operating
system, against written and synced (``fsync``), through the runtime's own log writer
(:class:`runtime.logfile.LogFile`). Medians and tails of ``--writes`` records, both measured in
one run on one disk (``--dir``: where the boat's log would go; an SD card is slower than a SSD).

    python bench/bench_log_sync.py --dir /var/log/usv --writes 400
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from runtime.logfile import LogFile  # noqa: E402

TICK_RECORD = {"t": 123.4, "utc": "2026-12-24T04:30:12.345Z", "x": 12.3, "y": 45.6, "lat": 22.25011, "lon": 113.53012,
               "heading": 1.2, "phase": "circle", "module": "circle", "outcome": "running", "stop_reason": None,
               "buoy_index": 0, "theta_total": -3.1, "rudder": 0.12, "keep_out": None, "steering_pwm": 1540,
               "throttle_pwm": 1550, "obstacle": False, "min_range": 8.7, "scan_age_ms": 12.0, "scan_stamp": 123.3,
               "progress": {"phase": "circle", "buoy_index": 0, "theta_total": -3.1, "entered": True},
               "tracks": [{"track_id": "T1", "status": "confirmed", "x_m": 20.0, "y_m": 30.0, "range_m": 8.7,
                           "cpa_m": 3.2, "tcpa_s": 4.1}], "avoid_track": None, "dry_run": False,
               "authority": {"held": True, "cause": None, "since": None, "yielded_to": None, "takeovers": 0},
               "link": {"heartbeat_age_s": 0.05, "mode": 0, "armed": True, "radar_blind": False}}


def measure(folder: Path, writes: int, sync: bool) -> list[float]:
    path = folder / f".bench-log-{os.getpid()}.jsonl"
    log = LogFile(path, tick_sync_s=1e9)   # the bench decides when to sync, not the writer's clock
    line = json.dumps(TICK_RECORD) + "\n"
    times = []
    try:
        for _ in range(writes):
            t0 = time.perf_counter()
            log.write(line, sync=sync)
            times.append(time.perf_counter() - t0)
    finally:
        log.close()
        path.unlink(missing_ok=True)
    return sorted(times)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--dir", type=Path, default=None, help="folder on the disk to measure (default: the temp folder)")
    ap.add_argument("--writes", type=int, default=400)
    args = ap.parse_args(argv)
    folder = args.dir or Path(tempfile.gettempdir())
    print(f"{len(json.dumps(TICK_RECORD)) + 1} bytes a tick record, {args.writes} writes each, in {folder}")
    for label, sync in (("written and flushed", False), ("written and synced (fsync)", True)):
        ts = measure(folder, args.writes, sync)
        print(f"{label:28s} median {1e6 * statistics.median(ts):7.0f} µs   p95 {1e6 * ts[int(0.95 * len(ts))]:7.0f} µs"
              f"   max {1e6 * ts[-1]:7.0f} µs")
    return 0


if __name__ == "__main__":
    sys.exit(main())
