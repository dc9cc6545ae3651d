"""The runtime's telemetry log (``--tlog``, runtime/tlog.py) read back by pymavlink, an
independent reader of the format, and the JSON-lines log's UTC and lat/lon beside the vehicle
clock and local metres; against the mock autopilot over real sockets."""

import math
import time
from datetime import datetime, timezone

import pytest
from pymavlink import mavutil

from test_authority import Radar, read_log, start_mock, start_runtime, steering_ticks, stop, wait_for
from runtime.embedded import free_port

R_EARTH_M = 6_371_000.0


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_the_tlog_holds_both_directions_and_the_log_carries_utc_and_lat_lon(tmp_path):
    p_rt = free_port()
    mock, _ = start_mock(tmp_path, [f"udpout:127.0.0.1:{p_rt}"])
    radar = Radar()
    tlog = tmp_path / "run.tlog"
    t0 = time.time()
    rt, log = start_runtime(tmp_path, f"udpin:127.0.0.1:{p_rt}", radar, "--tlog", str(tlog))
    try:
        assert wait_for(lambda: len(steering_ticks(log)) >= 10, 45), [r.get("event") for r in read_log(log)]
    finally:
        stop(rt)
        stop(mock)
        radar.close()
    t1 = time.time()
    conn = mavutil.mavlink_connection(str(tlog), dialect="ardupilotmega")
    msgs = []
    while (m := conn.recv_match()) is not None:
        msgs.append(m)
    kinds = {(m.get_srcSystem(), m.get_type()) for m in msgs}
    assert {(1, "HEARTBEAT"), (1, "GLOBAL_POSITION_INT"), (255, "HEARTBEAT"), (255, "RC_CHANNELS_OVERRIDE"),
            (255, "COMMAND_LONG")} <= kinds, sorted(kinds)
    stamps = [m._timestamp for m in msgs]
    assert t0 - 1 <= stamps[0] and stamps[-1] <= t1 + 1 and all(b >= a for a, b in zip(stamps, stamps[1:]))

    records = read_log(log)
    start = next(r["mission_start"] for r in records if "mission_start" in r)
    lat0, lon0 = start["origin"]
    ticks = [r for r in records if r.get("module") and r.get("x") is not None]
    assert ticks
    for r in ticks:
        utc = datetime.fromisoformat(r["utc"].replace("Z", "+00:00"))
        assert utc.tzinfo == timezone.utc and t0 - 1 <= utc.timestamp() <= t1 + 1
        # a sphere's small-offset formulas, not the runtime's WGS-84 conversion: within 0.5 m at < 100 m
        east = math.radians(r["lon"] - lon0) * R_EARTH_M * math.cos(math.radians(lat0))
        north = math.radians(r["lat"] - lat0) * R_EARTH_M
        assert abs(east - r["x"]) < 0.5 and abs(north - r["y"]) < 0.5, r
    assert all("utc" in r for r in records)
