"""``usv-replay FILE.mcap``: a mission's summary and its chart, from its recording alone.

Reads the recording's JSON topics (:mod:`runtime.recording.topics`: the mission start, every
tick's status, the summary, and in the embedded simulator the world's truth), prints the
buoys inspected and when, the closest approaches, the orbit cross-track RMS and the module
switches, and redraws the mission PNG with :func:`runtime.plot.mission_chart` — the same
chart the embedded simulator draws, so a real boat's recording gives the same picture.

A recording cut short (the runtime killed, a power cut: no summary and no index at its end,
its last chunk half written) is read record by record from the start: every complete message
is recovered, the cut chunk's as far as its compressed data goes, and a warning says how many
bytes at the tail could not be read.

Exit codes: 0 done (a recording cut short too: a warning says what was lost); 2 the file is
missing, corrupt, not MCAP or holds no mission.
"""

from __future__ import annotations

import argparse
import json
import math
import struct
import sys
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from mcap.reader import make_reader

from runtime import constants as C
from runtime import mission_figures as figures
from runtime.run_report import near_own_track, orbit_cross_track
from runtime.plot import mission_chart
from runtime.recording import topics as T
from runtime.settings import EXIT_BAD_INPUT, EXIT_OK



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
    cut: dict | None = None
    """For a recording cut short (:func:`recover_recording`): what was read and lost; None for a whole one."""


WANTED = {T.MISSION, T.STATUS, T.SUMMARY, T.WORLD_TRUTH, T.WORLD_RECORD}


def read_recording(path: Path) -> Recording:
    """Every message of ``path``: through its index when the file is whole, else record by
    record (:func:`recover_recording`); :class:`ReplayError` for a file that holds no mission."""
    path, rec = Path(path), Recording()
    try:
        with open(path, "rb") as f:
            reader = make_reader(f)
            if reader.get_summary() is None:
                raise _Cut()
            for _schema, channel, message in reader.iter_messages(log_time_order=False):   # as written
                rec.counts[channel.topic] += 1
                if channel.topic in WANTED:
                    _take(rec, channel.topic, json.loads(message.data))
    except OSError as e:
        raise ReplayError(f"cannot read {path}: {e.strerror or e}") from None
    except Exception:   # no summary, or the mcap reader's and the decompressors' errors: read what is there
        rec = recover_recording(path)
    if rec.mission is None:
        damaged = "" if rec.cut is None else " in what could be read (truncated or corrupt)"
        raise ReplayError(f"{path} holds no mission start ({T.MISSION}){damaged}: not a readable usv-runtime "
                          "recording")
    return rec


class _Cut(Exception):
    """The file has no summary section: read it record by record."""


_MAGIC = b"\x89MCAP0\r\n"
_HEADER, _CHANNEL, _MESSAGE, _CHUNK, _FOOTER = 0x01, 0x04, 0x05, 0x06, 0x02


def recover_recording(path: Path) -> Recording:
    """Every complete message of an MCAP file read from its start, without its summary or index:
    the file of a runtime that was killed or lost power. A chunk cut short is decompressed as far
    as its data goes. ``Recording.cut`` says what was read and what was lost."""
    path, rec = Path(path), Recording()
    try:
        data = path.read_bytes()
    except OSError as e:
        raise ReplayError(f"cannot read {path}: {e.strerror or e}") from None
    if not data.startswith(_MAGIC):
        raise ReplayError(f"{path} is not a readable MCAP recording (truncated or corrupt): no MCAP magic at its start")
    topics: dict[int, str] = {}
    cut = {"file_bytes": len(data), "read_bytes": len(_MAGIC), "tail_bytes": 0, "messages": 0,
           "messages_from_tail": 0, "undecodable": 0, "summary": False, "corrupt": None}

    def take(op: int, body: bytes) -> None:
        if op == _CHANNEL and len(body) >= 8:
            (n,) = struct.unpack_from("<I", body, 4)
            topics[struct.unpack_from("<H", body, 0)[0]] = body[8:8 + n].decode("utf-8", "replace")
        elif op == _MESSAGE and len(body) >= 22:
            topic = topics.get(struct.unpack_from("<H", body, 0)[0])
            if topic is None:
                cut["undecodable"] += 1
                return
            cut["messages"] += 1
            rec.counts[topic] += 1
            if topic in WANTED:
                try:
                    _take(rec, topic, json.loads(body[22:]))
                except (ValueError, KeyError, TypeError):
                    cut["undecodable"] += 1

    pos = len(_MAGIC)
    while pos + 9 <= len(data):
        op, length = struct.unpack_from("<BQ", data, pos)
        body_at = pos + 9
        if length > len(data) - body_at:   # the record the writer was in the middle of
            if op == _CHUNK:
                before = cut["messages"]
                try:
                    _records(_chunk_records(data[body_at:], whole=False), take)
                except Exception as e:   # corrupt compressed data: what came before it is kept
                    cut["corrupt"] = f"{type(e).__name__}: {e}"
                cut["messages_from_tail"] = cut["messages"] - before
            break
        body = data[body_at:body_at + length]
        try:
            if op == _CHUNK:
                _records(_chunk_records(body, whole=True), take)
            else:
                take(op, body)
        except Exception as e:   # a damaged record: stop at it
            cut["corrupt"] = f"{type(e).__name__}: {e}"
            break
        pos = body_at + length
        cut["read_bytes"] = pos
        if op == _FOOTER:
            cut["summary"] = True
            break
    cut["tail_bytes"] = len(data) - cut["read_bytes"] if not cut["summary"] else 0
    rec.cut = cut
    return rec


def _chunk_records(body: bytes, whole: bool) -> bytes:
    """The records inside a chunk record's body; of a chunk cut short, as many bytes as its
    compressed data yields."""
    _start, _end, size, _crc, n = struct.unpack_from("<QQQII", body, 0)
    compression = body[32:32 + n].decode()
    payload = body[32 + n + 8:]
    if compression == "":
        return payload
    if compression == "zstd":
        import zstandard
        if whole:
            return zstandard.ZstdDecompressor().decompress(payload, max_output_size=size)
        return zstandard.ZstdDecompressor().decompressobj().decompress(payload)
    if compression == "lz4":
        import lz4.frame
        return lz4.frame.LZ4FrameDecompressor().decompress(payload)
    raise ValueError(f"unknown chunk compression {compression!r}")


def _records(buf: bytes, take) -> None:
    """Each complete (opcode, body) of a run of records; a record cut short at the end is left."""
    p = 0
    while p + 9 <= len(buf):
        op, length = struct.unpack_from("<BQ", buf, p)
        if length > len(buf) - p - 9:
            return
        take(op, buf[p + 9:p + 9 + length])
        p += 9 + length


def cut_warning(path: Path, cut: dict) -> str:
    """What a recording cut short lost, in one line."""
    tail, from_tail = cut["tail_bytes"], cut["messages_from_tail"]
    text = (f"{path} was cut short (no summary or index at its end: the runtime did not finish the file); "
            f"recovered {cut['messages']} messages")
    if tail and from_tail:
        text += (f", {from_tail} of them from the last {tail:,} of its {cut['file_bytes']:,} bytes, a chunk cut "
                 "mid-write: the messages after them in that chunk are lost")
    elif tail:
        text += f"; the last {tail:,} of its {cut['file_bytes']:,} bytes, a record cut mid-write, are lost"
    else:
        text += f" from all of its {cut['file_bytes']:,} bytes"
    if cut["corrupt"]:
        text += f"; stopped at damaged data ({cut['corrupt']})"
    return text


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
    """(x, y, t, module) of every tick the decide unit decided on the way (the runner's own
    track: not the tick that found the mission done)."""
    return [(s["x"], s["y"], s["t"], s["module"]) for s in rec.status
            if s.get("phase") not in (None, "done") and s.get("x") is not None]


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
    """(mission time, from, to) of every change of the module that steered, counted from the
    recorded ticks as the runtime counts them (:func:`runtime.mission_figures.module_switches`)."""
    return figures.module_switches(rec.status)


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
    own = (rec.summary or {}).get("summary") or {}
    surface = lambda v: (v or {}).get("surface_m")   # noqa: E731
    return {
        "mission": m.get("mission"), "ticks": len(rec.status),
        # the runtime's own figures when its summary was recorded; else counted from the ticks as it counts them
        "mission_time_s": own.get("mission_time_s", figures.mission_time_s(rec.status)),
        "module_switch_count": own.get("module_switches", len(module_switches(rec))),
        "exit_code": (rec.summary or {}).get("exit_code"),
        "inspected": [{"buoy": b, "t": t} for b, t in inspections(rec)],
        "module_switches": [{"t": t, "from": a, "to": b} for t, a, b in module_switches(rec)],
        "closest_radar_return_m": min(nearest) if nearest else None,
        "closest_radar_track_m": closest_tracks(rec),
        "closest_approach_m": {k: surface(v) for k, v in (world.get("obstacles") or {}).items()},
        "closest_buoy_m": {k: surface(v) for k, v in (world.get("buoys") or {}).items()},
        "orbit_cross_track": orbit_cross_track(track, m["buoy_xy"], radii),
        "topics": dict(sorted(rec.counts.items())),
        "cut": rec.cut,
    }


def summary_lines(s: dict) -> list[str]:
    xt = s["orbit_cross_track"]
    exit_code = "unknown (no summary record)" if s["exit_code"] is None else s["exit_code"]
    lines = [f"exit {exit_code}; mission time {s['mission_time_s'] or 0:.1f} s (vehicle clock); "
             f"{s['ticks']} ticks; module switches {s['module_switch_count']}",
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
    closest = {k: (v or {}).get("surface_m") for k, v in ((rec.world or {}).get("obstacles") or {}).items()}
    labels = [vid + (f": closest {closest[vid]:.1f} m" if closest.get(vid) is not None else "") for vid in by_vessel]
    chart = mission_chart([(x, y, mod) for x, y, _t, mod in track],
                          [(bid, *xy, r) for bid, xy, r in zip(m["buoy_ids"], m["buoy_xy"], radii)],
                          m["home_xy"], obstacles=obstacles, title=title, lines=lines, obstacle_labels=labels,
                          time_marks=[(t, x, y) for x, y, t, _mod in track], origin=m.get("origin"))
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
    if rec.cut is not None:
        print(f"usv-replay: warning: {cut_warning(args.recording, rec.cut)}", file=sys.stderr)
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
