"""``usv-replay FILE.mcap``: a mission's summary and its chart, from its recording alone.

Reads the recording's JSON topics (:mod:`runtime.recording.topics`: the mission start, every
tick's status, the summary, and in the embedded simulator the world's truth), prints the
buoys inspected and when, the closest approaches, the orbit cross-track RMS and the module
switches, and redraws the mission PNG with :func:`runtime.plot.mission_chart` — the same
chart the embedded simulator draws, so a real boat's recording gives the same picture.

Exit codes: 0 done; 2 the file is missing, truncated, corrupt or holds no mission.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from mcap.reader import make_reader

from runtime import constants as C
from runtime.embedded import near_own_track, orbit_cross_track
from runtime.plot import mission_chart
from runtime.recording import topics as T
from runtime.settings import EXIT_BAD_INPUT, EXIT_OK

POLICY_MODULES = ("goal", "circle", "avoid")


class ReplayError(ValueError):
    """A recording that cannot be replayed (missing, truncated, corrupt, no mission in it)."""


@dataclass
class Recording:
    """What ``usv-replay`` reads from a recording: its JSON records, and a count per topic."""

    mission: dict | None = None
    status: list[dict] = field(default_factory=list)
    summary: dict | None = None
    truth: list[dict] = field(default_factory=list)
    world: dict | None = None
    counts: Counter = field(default_factory=Counter)


def read_recording(path: Path) -> Recording:
    """Every message of ``path``, read in full; :class:`ReplayError` for a file that is not a
    complete MCAP recording of a mission."""
    path, rec = Path(path), Recording()
    wanted = {T.MISSION, T.STATUS, T.SUMMARY, T.WORLD_TRUTH, T.WORLD_RECORD}
    try:
        with open(path, "rb") as f:
            reader = make_reader(f)
            if reader.get_summary() is None:
                raise ReplayError(f"{path} has no summary section: the recording is truncated (the runtime "
                                  "was stopped before it finished the file)")
            for _schema, channel, message in reader.iter_messages(log_time_order=False):   # as written
                rec.counts[channel.topic] += 1
                if channel.topic in wanted:
                    _take(rec, channel.topic, json.loads(message.data))
    except OSError as e:
        raise ReplayError(f"cannot read {path}: {e.strerror or e}") from None
    except ReplayError:
        raise
    except Exception as e:   # the mcap reader's and the decompressors' errors for a damaged file
        raise ReplayError(f"{path} is not a readable MCAP recording (truncated or corrupt): "
                          f"{type(e).__name__}: {e}") from None
    if rec.mission is None:
        raise ReplayError(f"{path} holds no mission start ({T.MISSION}): not a usv-runtime recording")
    return rec


def _take(rec: Recording, topic: str, data: dict) -> None:
    if topic == T.MISSION:
        rec.mission = data["mission_start"]
    elif topic == T.STATUS:
        rec.status.append(data)
    elif topic == T.SUMMARY:
        rec.summary = data
    elif topic == T.WORLD_TRUTH:
        rec.truth.append(data)
    else:
        rec.world = data


def track_of(rec: Recording) -> list[tuple[float, float, float, str]]:
    """(x, y, t, module) of every tick a policy decided (the runner's own track)."""
    return [(s["x"], s["y"], s["t"], s["module"]) for s in rec.status
            if s.get("phase") is not None and s.get("x") is not None]


def inspections(rec: Recording) -> list[tuple[str, float]]:
    """(buoy id, mission time) of each buoy inspected: the tick its orbit ended (the next buoy,
    or the return home, began)."""
    ids, out, last = rec.mission["buoy_ids"], [], None
    for s in rec.status:
        if s.get("phase") is None:
            continue
        here = (s["phase"], s.get("buoy_index"))
        if last is not None and last[0] == "circle" and here != last:
            out.append((ids[last[1]], s["t"]))
        last = here
    return out


def module_switches(rec: Recording) -> list[tuple[float, str, str]]:
    """(mission time, from, to) of every change of the module that steered."""
    out, last = [], None
    for s in rec.status:
        if s.get("phase") is None or s["module"] not in POLICY_MODULES:
            continue
        if last is not None and s["module"] != last:
            out.append((s["t"], last, s["module"]))
        last = s["module"]
    return out


def closest_tracks(rec: Recording) -> dict[str, float]:
    """The nearest each radar vessel track came (range, centre to centre), by track id."""
    out: dict[str, float] = {}
    for s in rec.status:
        for k in s.get("tracks") or []:
            if k.get("buoy_index") is None and k.get("range_m") is not None:
                out[k["track_id"]] = min(out.get(k["track_id"], math.inf), k["range_m"])
    return out


def mission_summary(rec: Recording) -> dict:
    """The figures ``usv-replay`` prints (and ``--json`` writes)."""
    m, track = rec.mission, track_of(rec)
    radii = m.get("orbit_radius_m") or [C.ORBIT_RADIUS_M] * len(m["buoy_ids"])
    nearest = [s["min_range"] for s in rec.status if s.get("min_range") is not None]
    world = rec.world or {}
    surface = lambda v: (v or {}).get("surface_m")   # noqa: E731
    return {
        "mission": m.get("mission"), "ticks": len(rec.status),
        "mission_time_s": track[-1][2] - track[0][2] if track else None,
        "exit_code": (rec.summary or {}).get("exit_code"),
        "inspected": [{"buoy": b, "t": t} for b, t in inspections(rec)],
        "module_switches": [{"t": t, "from": a, "to": b} for t, a, b in module_switches(rec)],
        "closest_radar_return_m": min(nearest) if nearest else None,
        "closest_radar_track_m": closest_tracks(rec),
        "closest_approach_m": {k: surface(v) for k, v in (world.get("obstacles") or {}).items()},
        "closest_buoy_m": {k: surface(v) for k, v in (world.get("buoys") or {}).items()},
        "orbit_cross_track": orbit_cross_track(track, m["buoy_xy"], radii),
        "topics": dict(sorted(rec.counts.items())),
    }


def summary_lines(s: dict) -> list[str]:
    xt = s["orbit_cross_track"]
    lines = [f"exit {s['exit_code']}; mission time {s['mission_time_s'] or 0:.1f} s (vehicle clock); "
             f"{s['ticks']} ticks; module switches {len(s['module_switches'])}",
             "inspected: " + (", ".join(f"{i['buoy']} at {i['t']:.1f} s" for i in s["inspected"]) or "none")]
    near = [f"{k} {v:.2f} m" for k, v in s["closest_approach_m"].items() if v is not None]
    near += [f"buoy {k} {v:.2f} m" for k, v in s["closest_buoy_m"].items() if v is not None]
    radar = s["closest_radar_return_m"]
    lines.append("closest approach (surface to own-ship centre, truth): " + ", ".join(near) if near else
                 "closest approach: radar " + ("clear" if radar is None else f"{radar:.2f} m (nearest return)"))
    if xt["rms_m"] is not None:
        lines.append(f"orbit cross-track RMS {xt['rms_m']:.3f} m, max {xt['max_m']:.3f} m")
    return lines


def redraw(rec: Recording, png: Path, title: str, lines) -> None:
    """The mission chart (:func:`runtime.plot.mission_chart`) from the recording."""
    m, track = rec.mission, track_of(rec)
    radii = m.get("orbit_radius_m") or [C.ORBIT_RADIUS_M] * len(m["buoy_ids"])
    by_vessel: dict[str, list] = {}
    for sample in rec.truth:
        for v in sample["obstacles"]:
            by_vessel.setdefault(v["id"], []).append((sample["t"], v["x"], v["y"]))
    obstacles = [near_own_track(rows, track) for rows in by_vessel.values()]
    chart = mission_chart([(x, y, mod) for x, y, _t, mod in track],
                          [(bid, *xy, r) for bid, xy, r in zip(m["buoy_ids"], m["buoy_xy"], radii)],
                          m["home_xy"], obstacles=obstacles, title=title, lines=lines)
    chart.save(png)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="usv-replay", description=__doc__.split("\n")[0],
                                 epilog=__doc__[__doc__.index("Exit codes"):])
    ap.add_argument("recording", type=Path, help="an MCAP file written by usv-runtime (--record, or the embedded "
                                                 "simulator's mission.mcap)")
    ap.add_argument("--png", type=Path, help="where to draw the mission chart (default: FILE with .png)")
    ap.add_argument("--json", action="store_true", help="print the summary as JSON")
    args = ap.parse_args(argv)
    try:
        rec = read_recording(args.recording)
    except ReplayError as e:
        print(f"usv-replay: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if not track_of(rec):
        print(f"usv-replay: {args.recording} holds no tick a policy steered: nothing to draw", file=sys.stderr)
        return EXIT_BAD_INPUT
    s = mission_summary(rec)
    lines = summary_lines(s)
    png = args.png or args.recording.with_suffix(".png")
    redraw(rec, png, f"usv-replay: {args.recording.name}", lines)
    if args.json:
        print(json.dumps(dict(s, png=str(png)), indent=2))
    else:
        for line in lines:
            print(f"usv-replay: {line}")
        print(f"usv-replay: wrote {png}")
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
