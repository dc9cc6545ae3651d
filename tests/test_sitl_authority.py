"""Who is in charge of the boat, on ArduRover SITL with the bare command (runtime/authority.py).

A second ground station (tests/sitl_support.py's :class:`SecondGcs`, system 255 component 190 as
QGroundControl) on SITL's SERIAL2 takes the boat over mid-orbit; ArduRover's own GCS failsafe,
fence and battery failsafe take it; the runtime must notice within one tick, stop overriding,
never switch the vehicle back by itself, and go on only where the rules say it may. The
vehicle's mode timeline is the second ground station's record of ArduRover's HEARTBEATs.
"""

from __future__ import annotations

import json
import math
import socket
import time

import numpy as np
import pytest

from runtime.authority import HOLD, MANUAL
from runtime.embedded import free_port
from runtime.radar_input import open_session
import sitl_support
from sitl_support import (SecondGcs, assert_no_leftovers, fly_on_sitl, my_children, report, require_mavproxy,
                          require_sitl, start_router, stop_router)
from test_sitl_missions import ONE_BUOY, VehicleClockCut, _assert_completed

pytestmark = pytest.mark.sitl
STEERING = ("circle", "goal", "avoid")
OBSERVER_RATES = {0: 10.0, 30: 10.0}
"""The second ground station's HEARTBEAT and ATTITUDE at 10 Hz: it stamps each mode it sees with
the vehicle clock to 0.1 s."""


@pytest.fixture
def children_before():
    require_sitl()
    return my_children()


class LogFollower:
    """The runtime's JSON-lines log read as it grows (complete lines only)."""

    def __init__(self, path):
        self.path, self.offset, self.records = path, 0, []

    def update(self) -> list[dict]:
        if not self.path.exists():
            return []
        with open(self.path) as f:
            f.seek(self.offset)
            lines = f.readlines()
        if lines and not lines[-1].endswith("\n"):
            lines.pop()
        self.offset += sum(len(ln.encode()) for ln in lines)
        new = [json.loads(ln) for ln in lines]
        self.records += new
        return new

    def has_event(self, prefix: str) -> dict | None:
        return next((r for r in self.records if r.get("event", "").startswith(prefix)), None)


class OperatorConsole:
    """The operator's side of the runtime's Zenoh keys: its status read, 'resume' sent. Joins the
    world simulator's listener once the runtime reports radar scans (the listener is up then)."""

    def __init__(self, endpoint: str):
        self.endpoint, self.session, self.status, self._commands = endpoint, None, [], None

    def join_when_ready(self, follower: LogFollower) -> bool:
        if self.session is None and follower.has_event("radar scans arriving"):
            self.session = open_session(connect=[self.endpoint])
            self.session.declare_subscriber("usv/runtime/status",
                                            lambda s: self.status.append(json.loads(s.payload.to_bytes())))
            self._commands = self.session.declare_publisher("usv/runtime/command")
        return self.session is not None

    def resume(self) -> None:
        self._commands.put(b"resume")

    def close(self) -> None:
        if self.session is not None:
            self.session.close()


def set_mode(gcs: SecondGcs, mode: int) -> None:
    mav = gcs.mavlink
    gcs.conn.mav.command_long_send(*gcs.vehicle, mav.MAV_CMD_DO_SET_MODE, 0, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                   mode, 0, 0, 0, 0, 0)


def steering_ticks(records):
    return [r for r in records if r.get("module") in STEERING]


@pytest.mark.timeout(420)
@pytest.mark.parametrize("via", ["serial2", "router"])
def test_operator_takes_over_mid_orbit_and_hands_back_on_sitl(tmp_path, capsys, children_before, monkeypatch, via):
    """Another ground station selects HOLD half way round the orbit: the runtime stops steering
    within one tick, publishes its status while it waits, leaves alone the MANUAL the operator
    then selects to drive by hand, and finishes the mission after the operator's 'resume'. The
    ground station on SITL's SERIAL2, or beside the runtime behind a real MAVProxy router
    (docs/companion-computer.md; SITL at 2x there, as tests/test_sitl_router.py says why)."""
    zenoh = f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}"
    router = None
    if via == "router":
        require_mavproxy()
        monkeypatch.setattr(sitl_support, "SITL_SPEEDUP", 2.0)
        p_router_in = free_port()
        router = start_router(f"udpin:127.0.0.1:{p_router_in}", 2, tmp_path, streamrate=-1)
        # one port for both: the ground station's HEARTBEAT rate only; the runtime's 25 Hz position stamps it
        gcs = SecondGcs(router.outputs[1], intervals={0: 10.0}).start()
        link = (f"udpin:127.0.0.1:{router.outputs[0]}", {2: f"udpclient:127.0.0.1:{p_router_in}"})
    else:
        p_gcs = free_port()
        gcs = SecondGcs(p_gcs, streams={}, intervals=OBSERVER_RATES).start()
        link = (None, {2: f"udpclient:127.0.0.1:{p_gcs}"})
    follower = LogFollower(tmp_path / "runtime-log.jsonl")
    console = OperatorConsole(zenoh)
    state = {"stage": "flying", "at": None}

    def script(log_path):
        follower.update()
        now = time.monotonic()
        if not console.join_when_ready(follower):
            return
        ticks = follower.records
        if state["stage"] == "flying":
            if any(r.get("phase") == "circle" and abs(r.get("theta_total") or 0.0) >= math.pi for r in ticks[-5:]):
                set_mode(gcs, HOLD)
                state.update(stage="taken", at=now)
        elif state["stage"] == "taken" and follower.has_event("authority lost") and now - state["at"] > 4.0:
            set_mode(gcs, MANUAL)          # the operator drives by hand: not a hand-back
            state.update(stage="by hand", at=now)
        elif state["stage"] == "by hand" and now - state["at"] > 3.0:
            console.resume()
            state.update(stage="resumed", at=now)

    mission = tmp_path / "one.yaml"
    mission.write_text(ONE_BUOY)
    try:
        run = fly_on_sitl(tmp_path, mission, link=link, during=script, zenoh_endpoint=zenoh, wall_timeout_s=300)
    finally:
        gcs.close()
        console.close()
        stop_router(router)
    status = console.status
    assert state["stage"] == "resumed", (state, run.diagnosis())
    _assert_completed(run, ["B1"])
    lost = next(r for r in run.log if r.get("event", "").startswith("authority lost"))
    back = next(r for r in run.log if r.get("event", "").startswith("authority back"))
    assert "HOLD" in lost["event"], lost
    t_hold = next(t for t, m in gcs.modes if m == HOLD and t is not None)
    between = [r for r in run.log if "module" in r and lost["t"] - 1.0 <= r["t"] <= back["t"]]
    steered_after = [r["t"] for r in between if r["module"] in STEERING and r["t"] > t_hold]
    # one control tick (0.2 s of the vehicle clock) may be in flight when the HOLD heartbeat lands
    assert not [t for t in steered_after if t > t_hold + 0.2 + 0.1], (t_hold, steered_after[:5])
    assert all(r["module"] == "yielded" for r in between if r["t"] > t_hold + 0.3)
    # the vehicle's modes while yielded: HOLD (the GCS), MANUAL (the GCS); nothing from the runtime
    modes_yielded = [m for t, m in gcs.modes if t is not None and t_hold <= t <= back["t"]]
    assert modes_yielded == [HOLD, MANUAL], gcs.modes
    yielded_status = [s for s in status if s.get("outcome") == "yielded"]
    assert len(yielded_status) >= 20, f"{len(yielded_status)} status messages while yielded"
    last = f"{max(steered_after):.2f} s" if steered_after else "none after it"
    xt = report(capsys, f"operator takeover ({via}): HOLD at t {t_hold:.1f} s, last steering tick {last}, yielded "
                        f"{back['t'] - lost['t']:.1f} s (vehicle)", run)
    assert xt["rms_m"] is not None
    assert run.contacts() == [], run.closest()
    assert_no_leftovers(children_before, run)


@pytest.mark.timeout(360)
def test_gcs_failsafe_hold_during_a_link_cut_then_the_mission_completes_on_sitl(tmp_path, capsys, children_before):
    """FS_GCS_ENABLE 1, FS_ACTION 2 (Hold): a 12 s cut (vehicle clock) of the runtime's link
    trips ArduRover's GCS failsafe (FS_GCS_TIMEOUT 5 s). Once the link is back the runtime takes
    MANUAL again (the one exception to never switching back) and completes the mission."""
    p_proxy, p_runtime = free_port(), free_port()
    proxy = VehicleClockCut(("127.0.0.1", p_proxy), ("127.0.0.1", p_runtime), cut_s=12.0).start()
    follower = LogFollower(tmp_path / "runtime-log.jsonl")
    cut = {}

    def cut_on_the_way(log_path):
        if cut:
            return
        for r in follower.update():
            if r.get("phase") == "circle" and abs(r.get("theta_total") or 0.0) >= 1.0:
                proxy.start_cut()
                cut["tick"] = r
                return

    mission = tmp_path / "one.yaml"
    mission.write_text(ONE_BUOY)
    try:
        run = fly_on_sitl(tmp_path, mission, sitl_params={"FS_GCS_ENABLE": 1, "FS_ACTION": 2},
                          runtime_args=("--override-timeout", "1"), during=cut_on_the_way,
                          link=(f"udpin:127.0.0.1:{p_runtime}", {2: f"udpclient:127.0.0.1:{p_proxy}"}))
    finally:
        proxy.close()
    assert cut, "no cut\n" + run.diagnosis()
    _assert_completed(run, ["B1"])
    ev = run.events
    held = next((e for e in ev if "GCS failsafe held it in HOLD" in e), None)
    assert held is not None, run.diagnosis()
    assert not any(e.startswith("authority lost") for e in ev), run.diagnosis()
    report(capsys, "GCS failsafe (12 s cut): HOLD, link back, mission resumed", run)
    assert run.contacts() == [], run.closest()
    assert_no_leftovers(children_before, run)


FENCE = {"FENCE_ENABLE": 1, "FENCE_TYPE": 2, "FENCE_RADIUS": 30, "FENCE_ACTION": 2}
"""A 30 m circle round home (AC_Fence's smallest radius); breached: Hold (Rover/fence.cpp)."""
FAR_BUOY = "buoys:\n  - id: B1\n    position: {x: 0.0, y: 40.0}\n    orbit_radius: 5.0\n"


@pytest.mark.timeout(300)
@pytest.mark.parametrize("what", ["fence", "battery"])
def test_the_autopilots_own_failsafe_wins_and_the_runtime_yields_on_sitl(tmp_path, capsys, children_before, what):
    """ArduRover's fence (a buoy beyond a 30 m circle fence) or battery failsafe (SIM_BATT_VOLTAGE
    dropped below BATT_LOW_VOLT mid-mission) puts the boat in HOLD: the runtime yields within a
    tick, quotes the autopilot, and with --on-takeover exit ends with code 6, leaving the vehicle
    in HOLD."""
    p_gcs = free_port()
    gcs = SecondGcs(p_gcs, streams={}, intervals=OBSERVER_RATES).start()
    follower = LogFollower(tmp_path / "runtime-log.jsonl")
    done = {}

    def drop_battery(log_path):
        if done:
            return
        for r in follower.update():
            if r.get("module") in STEERING and r.get("t", 0) > 0 and gcs.vehicle is not None:
                mav = gcs.mavlink
                gcs.conn.mav.param_set_send(*gcs.vehicle, b"SIM_BATT_VOLTAGE", 10.0, mav.MAV_PARAM_TYPE_REAL32)
                done["t"] = r["t"]
                return

    if what == "fence":
        params, mission_text, during = FENCE, FAR_BUOY, None
    else:
        params = {"BATT_LOW_VOLT": 11.0, "BATT_LOW_TIMER": 1, "BATT_FS_LOW_ACT": 2}
        mission_text, during = ONE_BUOY, drop_battery
    mission = tmp_path / "one.yaml"
    mission.write_text(mission_text)
    try:
        run = fly_on_sitl(tmp_path, mission, sitl_params=params, runtime_args=("--on-takeover", "exit"),
                          link=(None, {2: f"udpclient:127.0.0.1:{p_gcs}"}), during=during, wall_timeout_s=240)
    finally:
        gcs.close()
    assert run.code == 6, run.diagnosis()
    lost = next(r for r in run.log if r.get("event", "").startswith("authority lost"))
    assert "HOLD" in lost["event"], lost
    said = {"fence": "fence", "battery": "batt"}[what]
    assert said in lost["event"].lower(), f"the autopilot's reason is not quoted: {lost['event']}\n{gcs.texts[-10:]}"
    t_hold = next(t for t, m in gcs.modes if m == HOLD and t is not None)
    steered_after = [r["t"] for r in run.ticks if r["module"] in STEERING and r["t"] > t_hold + 0.3]
    assert steered_after == [], (t_hold, steered_after[:5])
    assert gcs.modes[-1][1] == HOLD, f"the vehicle was switched out of HOLD: {gcs.modes}"
    report(capsys, f"{what} failsafe: {lost['event'][:140]}", run)
    assert run.contacts() == [], run.closest()
    assert_no_leftovers(children_before, run)


class Transmitter:
    """The safety pilot's RC transmitter as SITL's receiver input: 16 channel PWMs (µs, little
    endian uint16) on UDP 5501 + 10·instance (ArduPilot's SITL_cmdline.cpp RCIN_PORT), 20 Hz."""

    def __init__(self):
        import threading
        self.pwm = [1500] * 16
        self.port: int | None = None
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def start(self, sitl) -> None:
        self.port = 5501 + 10 * sitl.instance
        self._thread.start()

    def _run(self) -> None:
        import struct
        while not self._stop.wait(0.05):
            self.sock.sendto(struct.pack("<16H", *self.pwm), ("127.0.0.1", self.port))

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join()
        self.sock.close()


SWITCH_CHANNEL = 7
SAFETY_PILOT = {f"RC{SWITCH_CHANNEL}_OPTION": 46, **{f"MODE{n}": 0 for n in range(1, 7)}}
"""RC7 is the override-enable switch (aux function 46); every position of the mode switch is
MANUAL, so that the transmitter appearing does not change the mode by itself."""


@pytest.mark.timeout(420)
def test_the_safety_pilots_override_switch_pauses_the_runtime_on_sitl(tmp_path, capsys, children_before):
    """The safety pilot flips the RC override-enable switch (RC7_OPTION 46) low half way round
    the orbit: ArduRover stops taking the overrides, the runtime sees RC_CHANNELS no longer echo
    them and pauses; the switch back high hands the boat back and the mission completes."""
    tx = Transmitter()
    tx.pwm[SWITCH_CHANNEL - 1] = 1900          # overrides enabled
    follower = LogFollower(tmp_path / "runtime-log.jsonl")
    state = {"stage": "flying", "at": None}

    def script(log_path):
        follower.update()
        now = time.monotonic()
        if state["stage"] == "flying":
            if any(r.get("phase") == "circle" and abs(r.get("theta_total") or 0.0) >= math.pi
                   for r in follower.records[-5:]):
                tx.pwm[SWITCH_CHANNEL - 1] = 1100   # the safety pilot takes the sticks
                state.update(stage="switched off", at=now)
        elif state["stage"] == "switched off" and follower.has_event("authority lost") and now - state["at"] > 3.0:
            tx.pwm[SWITCH_CHANNEL - 1] = 1900       # and hands back
            state.update(stage="switched on", at=now)

    mission = tmp_path / "one.yaml"
    mission.write_text(ONE_BUOY)
    try:
        run = fly_on_sitl(tmp_path, mission, sitl_params=SAFETY_PILOT, on_start=tx.start, during=script,
                          wall_timeout_s=300)
    finally:
        tx.close()
    assert state["stage"] == "switched on", (state, run.diagnosis())
    _assert_completed(run, ["B1"])
    lost = next(r for r in run.log if r.get("event", "").startswith("authority lost"))
    back = next(r for r in run.log if r.get("event", "").startswith("authority back"))
    assert "no longer follows the runtime's RC overrides" in lost["event"], lost
    assert "override switch is back on" in back["event"], back
    assert all(r["module"] == "yielded" for r in run.ticks if lost["t"] < r["t"] < back["t"])
    report(capsys, f"safety pilot's switch: paused {back['t'] - lost['t']:.1f} s (vehicle)", run)
    assert run.contacts() == [], run.closest()
    assert_no_leftovers(children_before, run)


@pytest.mark.timeout(480)
def test_autopilot_reboot_mid_orbit_then_the_mission_completes_on_sitl(tmp_path, capsys, children_before):
    """An autopilot restart mid-orbit, as an operator does it: ArduRover refuses
    MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN while armed (GCS_Common.cpp: "refuse reboot when armed"),
    so the operator disarms (the runtime yields), reboots (the vehicle's clock goes back; it
    comes up disarmed in MANUAL and needs its GPS and EKF again) and sends 'resume': the runtime
    carries its mission clock on, arms (--arm) once ArduRover allows it and completes the orbit
    it had started, keeping the angle already flown."""
    p_gcs = free_port()
    zenoh = f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}"
    gcs = SecondGcs(p_gcs, streams={}, intervals=OBSERVER_RATES).start()
    follower = LogFollower(tmp_path / "runtime-log.jsonl")
    console = OperatorConsole(zenoh)
    state = {"stage": "flying", "at": None}

    def command(cmd, *params):
        mav = gcs.mavlink
        p = list(params) + [0.0] * (7 - len(params))
        gcs.conn.mav.command_long_send(*gcs.vehicle, cmd, 0, *p)

    def operator(log_path):
        follower.update()
        if not console.join_when_ready(follower) or gcs.vehicle is None:
            return
        mav, now = gcs.mavlink, time.monotonic()
        if state["stage"] == "flying":
            tick = next((r for r in follower.records[-5:] if r.get("phase") == "circle"
                         and abs(r.get("theta_total") or 0.0) >= math.pi), None)
            if tick is not None:
                command(mav.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1)      # refused: armed
                state.update(stage="refused?", at=now, tick=tick)
        elif state["stage"] == "refused?" and now - state["at"] > 1.0:
            state["refused"] = gcs.acks.get(mav.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN)
            command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0)
            state.update(stage="disarmed", at=now)
        elif state["stage"] == "disarmed" and follower.has_event("authority lost"):
            gcs.acks.pop(mav.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, None)
            command(mav.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1)
            state.update(stage="rebooting", at=now)
        elif state["stage"] == "rebooting" and follower.has_event("autopilot restarted"):
            console.resume()
            state.update(stage="resumed", at=now)

    mission = tmp_path / "one.yaml"
    mission.write_text(ONE_BUOY)
    try:
        run = fly_on_sitl(tmp_path, mission, link=(None, {2: f"udpclient:127.0.0.1:{p_gcs}"}), during=operator,
                          zenoh_endpoint=zenoh, wall_timeout_s=360)
    finally:
        gcs.close()
        console.close()
    assert state["stage"] == "resumed", (state, gcs.acks, run.diagnosis())
    assert state["refused"] == 4, f"ArduRover answered {state['refused']} to a reboot while armed (4: FAILED)"
    ev = run.events
    assert any(e.startswith("authority back") for e in ev) and "armed (--arm)" in ev, run.diagnosis()
    stale = [e for e in ev if e.startswith("radar stale")]
    assert not stale, f"the radar went stale after the restart: {len(stale)} times"
    _assert_completed(run, ["B1"])
    ticks = [r for r in run.ticks if r.get("phase") == "circle"]
    assert all(b["t"] > a["t"] for a, b in zip(ticks, ticks[1:])), "the mission clock went back"
    restart = next(r for r in run.log if r.get("event", "").startswith("autopilot restarted"))
    report(capsys, f"autopilot reboot at θ_total {state['tick']['theta_total']:+.2f} rad: "
                   f"{restart['event'][:90]}", run)
    assert run.contacts() == [], run.closest()
    assert_no_leftovers(children_before, run)


GLITCH_DEG = 0.0005
"""SIM_GPS1_GLTCH_X: the simulated GPS reports its latitude this many degrees off (55.6 m north)."""


class TruthGcs(SecondGcs):
    """The second ground station also keeps SITL's true position (SIMSTATE, which the GPS glitch
    does not touch; the world simulator's record follows the vehicle's reported position)."""

    def __init__(self, port):
        super().__init__(port, streams={}, intervals={**OBSERVER_RATES, 164: 10.0})
        self.truth: list[tuple[float, float, float]] = []

    def _take(self, msg) -> None:
        super()._take(msg)
        if msg.get_type() == "SIMSTATE":
            self.truth.append((self.boot_s, msg.lat * 1e-7, msg.lng * 1e-7))

    def closest_m(self, origin, xy) -> float:
        from runtime.conventions import geodetic_to_enu
        return min(math.hypot(*(np.subtract(geodetic_to_enu(lat, lon, *origin), xy))) for _, lat, lon in self.truth)


@pytest.mark.timeout(480)
def test_a_gps_glitch_is_not_steered_on_on_sitl(tmp_path, capsys, children_before):
    """SITL's GPS jumps 55 m north mid-orbit (SIM_GPS1_GLTCH_X) until the runtime has asked
    for HOLD: the runtime never steers on a position the boat could not have reached — it
    coasts, asks for HOLD when the jump persists (5 s), and says so. The glitch then clears,
    the operator checks the boat and sends 'resume', and the mission completes. Contact is
    judged on SITL's true position (SIMSTATE): the world simulator's record follows the
    vehicle's reported, glitched, position."""
    p_gcs = free_port()
    zenoh = f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}"
    gcs = TruthGcs(p_gcs).start()
    follower = LogFollower(tmp_path / "runtime-log.jsonl")
    console = OperatorConsole(zenoh)
    state = {"stage": "flying", "at": None}

    def glitch(value):
        gcs.conn.mav.param_set_send(*gcs.vehicle, b"SIM_GPS1_GLTCH_X", value, gcs.mavlink.MAV_PARAM_TYPE_REAL32)

    def script(log_path):
        follower.update()
        if not console.join_when_ready(follower) or gcs.vehicle is None:
            return
        now = time.monotonic()
        if state["stage"] == "flying":
            if any(r.get("phase") == "circle" and abs(r.get("theta_total") or 0.0) >= math.pi
                   for r in follower.records[-5:]):
                glitch(GLITCH_DEG)
                state.update(stage="glitch", at=now)
        elif state["stage"] == "glitch" and (follower.has_event("authority lost") or now - state["at"] > 20.0):
            glitch(0.0)
            state.update(stage="cleared", at=now)
        elif state["stage"] == "cleared" and now - state["at"] > 8.0:
            console.resume()
            state.update(stage="resumed", at=now,
                         losses=sum(r.get("event", "").startswith("authority lost") for r in follower.records))
        elif state["stage"] == "resumed" and now - state["at"] > 8.0 and \
                sum(r.get("event", "").startswith("authority lost") for r in follower.records) > state["losses"]:
            console.resume()   # the EKF's way back to the true position is a jump too
            state.update(at=now, losses=state["losses"] + 1)

    mission = tmp_path / "one.yaml"
    mission.write_text(ONE_BUOY)
    try:
        run = fly_on_sitl(tmp_path, mission, link=(None, {2: f"udpclient:127.0.0.1:{p_gcs}"}), during=script,
                          zenoh_endpoint=zenoh, wall_timeout_s=360)
    finally:
        gcs.close()
        console.close()
    ev = [(r["t"], r["event"]) for r in run.log if "event" in r]
    assert state["stage"] == "resumed", (state, run.diagnosis())
    jump = next((r for r in run.log if r.get("event", "").startswith("position jump:")), None)
    hold = next((r for r in run.log if r.get("event", "").startswith("authority lost")), None)
    back = next((r for r in run.log if r.get("event", "").startswith("authority back")), None)
    assert jump is not None and hold is not None and back is not None, run.diagnosis()
    assert "asked for HOLD" in hold["event"] and HOLD in [m for _, m in gcs.modes], (hold, gcs.modes)
    # between the jump and the hand-back nothing steered: coasting, then yielded
    between = {r["module"] for r in run.ticks if jump["t"] <= r["t"] < back["t"]}
    assert between <= {"position jump", "yielded"}, between
    assert hold["t"] - jump["t"] == pytest.approx(5.0, abs=0.5)
    _assert_completed(run, ["B1"])
    start = next(r["mission_start"] for r in run.log if "mission_start" in r)
    true_closest = gcs.closest_m(start["origin"], start["buoy_xy"][0]) - 0.8   # the buoy's radius
    assert len(gcs.truth) > 100 and true_closest > 1.0, f"true closest approach to B1's surface {true_closest:.2f} m"
    report(capsys, f"GPS glitch {GLITCH_DEG}° lat: jump seen at t {jump['t']:.1f} s, HOLD at {hold['t']:.1f} s; "
                   f"true closest B1 surface {true_closest:.2f} m (SIMSTATE)", run)
    assert_no_leftovers(children_before, run)
