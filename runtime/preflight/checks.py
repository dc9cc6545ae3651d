"""The preflight checks: pure functions from gathered facts to :class:`Check` lines.

A fail makes the mission unsafe or impossible (no position, not a boat, overrides the vehicle
will ignore); a warn is a risk the user may accept; an unknown is what could not be judged (a
warning too). Each check cites the ArduPilot source that gives its parameters their meaning.
:func:`run_checks` gives the whole table; :func:`recommended_changes` the parameters ``--fix``
writes. Nothing here does I/O.
"""

from __future__ import annotations

from runtime import constants as C
from runtime.control import RADAR_STALE_S
from runtime.conventions import normalised_to_pwm
from runtime.link import ARDUROVER_MODES, OVERRIDE_TIMEOUT_ADVISED_S, OVERRIDE_TIMEOUT_PARAM, override_timeout_verdict
from runtime.preflight.facts import CAUTIONS, FAIL, PASS, UNKNOWN, WARN, Check, Expectations, ParamChange, \
    PolicyFacts, RadarFacts, VehicleFacts
from runtime.preflight.safety import FS_ACTION_ADVISED, FS_ACTIONS_THAT_STOP, check_battery_failsafe, \
    check_ekf_failsafe, check_fence, check_gcs_failsafe, check_rc_options, check_safety_pilot

BOAT_FRAME_CLASS = 2
FRAME_CLASSES = {0: "undefined", 1: "rover", 2: "boat", 3: "balance bot"}
MAV_TYPE_GROUND_ROVER, MAV_TYPE_SURFACE_BOAT = 10, 11
OLDEST_TESTED_VERSION = (4, 0, 0)
GCS_SYSID_NAMES = ("MAV_GCS_SYSID", "SYSID_MYGCS")
"""ArduPilot 4.7's name first, then the name before it."""


def _fmt(version) -> str:
    return ".".join(str(v) for v in version)


def gcs_sysid_param(params: dict) -> str:
    """The name this firmware gives the GCS system id parameter."""
    return next((n for n in GCS_SYSID_NAMES if n in params), GCS_SYSID_NAMES[0])


# --------------------------------------------------------------------------- the vehicle
def check_found(v: VehicleFacts) -> Check:
    if not v.found and v.refused:
        return Check("vehicle.found", FAIL, f"{v.refused} on {v.connection}: no autopilot, SITL or router is "
                     "listening there", "start the autopilot (or SITL, or the MAVLink router), or correct the port "
                     "in --link")
    if not v.found:
        return Check("vehicle.found", FAIL, f"no autopilot answered on {v.connection} within {v.waited_s:.0f} s "
                     "(--connect-timeout)",
                     "check the connection string, the cable or radio, and that the autopilot is powered")
    return Check("vehicle.found", PASS, f"system {v.system_id} on {v.connection}")


def check_boat(v: VehicleFacts) -> Check:
    """FRAME_CLASS 0 undefined, 1 rover, 2 boat, 3 balance bot (Rover/defines.h ``frame_class``)."""
    frame = v.params.get("FRAME_CLASS")
    if frame is None:
        return Check("vehicle.boat", FAIL, "FRAME_CLASS not reported: not ArduRover firmware?",
                     "fly ArduRover with FRAME_CLASS 2 (boat)")
    if int(frame) != BOAT_FRAME_CLASS:
        return Check("vehicle.boat", FAIL, f"FRAME_CLASS {int(frame)} ({FRAME_CLASSES.get(int(frame), 'unknown')}): "
                     "not a boat; the runtime and its policies are for boats",
                     "if this is a boat, set FRAME_CLASS 2 and reboot the autopilot")
    return Check("vehicle.boat", PASS, "FRAME_CLASS 2 (boat)")


def check_firmware(v: VehicleFacts) -> Check:
    """ArduRover's HEARTBEAT type is MAV_TYPE_GROUND_ROVER, or MAV_TYPE_SURFACE_BOAT for FRAME_CLASS 2."""
    if v.autopilot != "ardupilot":
        return Check("vehicle.firmware", FAIL, f"autopilot {v.autopilot or 'unknown'}, not ArduPilot: the runtime "
                     "speaks ArduRover's modes and parameters", "fly ArduRover firmware")
    if v.mav_type not in (MAV_TYPE_GROUND_ROVER, MAV_TYPE_SURFACE_BOAT):
        return Check("vehicle.firmware", FAIL, f"ArduPilot, but its HEARTBEAT type {v.mav_type} is no rover or boat",
                     "fly ArduRover firmware")
    if v.version is None:
        return Check("vehicle.firmware", WARN, "ArduRover, version not reported (AUTOPILOT_VERSION)")
    name = f"ArduRover {_fmt(v.version)}{'-' + v.version_type if v.version_type else ''}"
    if tuple(v.version) < OLDEST_TESTED_VERSION:
        return Check("vehicle.firmware", WARN, f"{name}: older than {_fmt(OLDEST_TESTED_VERSION)}, which this runtime "
                     "was never flown on", "update ArduRover")
    return Check("vehicle.firmware", PASS, name)


def check_system_id(v: VehicleFacts, e: Expectations) -> Check:
    if v.system_id == e.source_system:
        return Check("vehicle.system_id", FAIL, f"the vehicle is system {v.system_id}, the runtime's own id "
                     "(--source-system): each would take the other's messages for its own",
                     "give the runtime another --source-system (and SYSID_MYGCS/MAV_GCS_SYSID the same)")
    if e.target_system is not None and v.system_id != e.target_system:
        return Check("vehicle.system_id", FAIL, f"--target-system {e.target_system}, but the vehicle found is "
                     f"system {v.system_id}", f"use --target-system {v.system_id}, or connect to the right vehicle")
    return Check("vehicle.system_id", PASS, f"system {v.system_id}")


# --------------------------------------------------------------------------- position
def check_gps(v: VehicleFacts) -> Check:
    if v.gps_fix_type >= 3:
        return Check("position.gps_fix", PASS, f"3D fix (type {v.gps_fix_type}), {v.satellites} satellites")
    return Check("position.gps_fix", FAIL, f"no 3D GPS fix after {v.waited_s:.0f} s (fix type {v.gps_fix_type}, "
                 f"{v.satellites} satellites)", "give the GPS open sky and time; check its wiring")


def check_global_position(v: VehicleFacts) -> Check:
    if v.global_position_ok:
        return Check("position.global", PASS, "the EKF has a global position")
    return Check("position.global", FAIL, f"the EKF has no global position after {v.waited_s:.0f} s: the runtime "
                 "places the mission and steers by it", "wait for the EKF to use the GPS")


def check_home(v: VehicleFacts) -> Check:
    if v.home_ok:
        return Check("position.home", PASS, "home is set")
    return Check("position.home", WARN, "home is not set: a mission without an origin is placed around the boat's "
                 "first position, and an RTL failsafe has nowhere to go", "wait for a position fix (ArduRover sets home)")


def arming_check_param(params: dict) -> str:
    """ARMING_CHECK, or ARMING_SKIPCHK where the firmware has it instead (ArduPilot 4.7 renamed it)."""
    return "ARMING_SKIPCHK" if "ARMING_SKIPCHK" in params and "ARMING_CHECK" not in params else "ARMING_CHECK"


def check_armable(v: VehicleFacts) -> Check:
    """MAVSDK's "armable" is SYS_STATUS's MAV_SYS_STATUS_PREARM_CHECK health bit. ArduPilot
    enables that bit only while some arming check is enabled, and sets it healthy when armed or
    the checks pass (libraries/GCS_MAVLink/GCS.cpp, ``update_sensor_status_flags``;
    libraries/AP_Arming/AP_Arming.cpp, ``get_enabled_checks``): with ARMING_CHECK 0 it is
    present, not enabled and never healthy, and the vehicle arms without checks. Not enabled is
    therefore unknown, not a failure."""
    if v.armed:
        return Check("position.armable", PASS, "armed")
    if v.armable:
        return Check("position.armable", PASS, "pre-arm checks pass")
    if v.prearm_check_enabled is False:
        name = arming_check_param(v.params)
        value = v.params.get(name)
        setting = f"{name} {value:g}" if value is not None else "no arming check enabled"
        on = "ARMING_CHECK 1" if name == "ARMING_CHECK" else "ARMING_SKIPCHK 0"
        return Check("position.armable", UNKNOWN, f"arming checks are off ({setting}; SYS_STATUS reports the pre-arm "
                     "check not enabled): the autopilot checks nothing before it arms, so arming itself is the test",
                     f"turn the arming checks back on ({on}) unless this boat is meant to arm without them")
    said = f": the autopilot says {v.prearm_texts[-1]!r}" if v.prearm_texts else ""
    return Check("position.armable", FAIL, f"pre-arm checks fail after {v.waited_s:.0f} s{said}; the throttle "
                 "runs only while armed", "clear the pre-arm failure the autopilot names")


# --------------------------------------------------------------------------- what the runtime relies on
def check_gcs_sysid(v: VehicleFacts, e: Expectations) -> Check:
    """ArduPilot drops RC_CHANNELS_OVERRIDE from any system but MAV_GCS_SYSID (SYSID_MYGCS before
    4.7), silently (``GCS_MAVLINK::handle_rc_channels_override``, libraries/GCS_MAVLink/GCS_Common.cpp)."""
    name = gcs_sysid_param(v.params)
    value = v.params.get(name)
    if value is None:
        return Check("runtime.gcs_sysid", FAIL, "SYSID_MYGCS / MAV_GCS_SYSID not reported: ArduRover takes RC "
                     "overrides only from that system", f"set {name} {e.source_system}")
    if int(value) != e.source_system:
        return Check("runtime.gcs_sysid", FAIL, f"{name} is {int(value)}: ArduRover ignores the RC overrides of the "
                     f"runtime (system {e.source_system})", f"set {name} {e.source_system} (--fix)")
    return Check("runtime.gcs_sysid", PASS, f"{name} {int(value)}: the runtime's overrides are taken")


def check_override_timeout(v: VehicleFacts, e: Expectations) -> Check:
    """RC_OVERRIDE_TIME: an override lasts this long after the last one; 0 ignores overrides,
    negative never lets them lapse (``RC_Channel::has_override``, libraries/RC_Channel/RC_Channel.cpp)."""
    if e.override_timeout_s is not None:   # the runtime sets it before it steers
        level, text = override_timeout_verdict(e.override_timeout_s)
        return Check("runtime.override_timeout", level, f"the runtime sets it (--override-timeout): {text}")
    level, text = override_timeout_verdict(v.params.get(OVERRIDE_TIMEOUT_PARAM))
    fix = "" if level == PASS else f"set {OVERRIDE_TIMEOUT_PARAM} {OVERRIDE_TIMEOUT_ADVISED_S:g} (--fix)"
    return Check("runtime.override_timeout", level, text, fix)


def rc_channel(params: dict, ch: int) -> tuple[float, float, float, float] | None:
    """(min, trim, max, dead zone) of RC channel ``ch``, None when not reported."""
    names = [f"RC{ch}_MIN", f"RC{ch}_TRIM", f"RC{ch}_MAX"]
    if not all(n in params for n in names):
        return None
    return (*(params[n] for n in names), params.get(f"RC{ch}_DZ", 0.0))


def check_rc_ranges(v: VehicleFacts, e: Expectations) -> Check:
    """RCn_MIN / _TRIM / _MAX / _DZ as ArduPilot scales an input (``pwm_to_angle_dz_trim``,
    libraries/RC_Channel/RC_Channel.cpp); the runtime maps its commands through the same range,
    so it asks min < trim < max where ArduPilot's own pre-arm check asks only min ≤ trim ≤ max."""
    if e.pwm is not None:
        return Check("runtime.rc_ranges", PASS, f"--pwm {','.join(map(str, e.pwm))}: the vehicle's ranges are not read")
    said, missing = [], []
    for what, ch in (("steering", e.steering_channel), ("throttle", e.throttle_channel)):
        rc = rc_channel(v.params, ch)
        if rc is None:
            missing.append(f"RC{ch}")
            continue
        lo, trim, hi, dz = rc
        if not lo < trim < hi:
            return Check("runtime.rc_ranges", FAIL, f"{what} RC{ch} min/trim/max {lo:g}/{trim:g}/{hi:g} µs is not "
                         "min < trim < max: the runtime's overrides would be scaled wrongly",
                         f"calibrate RC{ch} (RC{ch}_MIN, _TRIM, _MAX)")
        if dz >= min(hi - trim, trim - lo):
            return Check("runtime.rc_ranges", FAIL, f"{what} RC{ch} dead zone {dz:g} µs covers its whole range: "
                         "no override moves it", f"lower RC{ch}_DZ")
        said.append(f"RC{ch} {lo:g}/{trim:g}/{hi:g} µs (dead zone {dz:g})")
    if missing:
        return Check("runtime.rc_ranges", WARN, f"{', '.join(missing)} range not reported: the runtime assumes "
                     "1000/1500/2000 µs", "set --pwm MIN,TRIM,MAX if the vehicle's differ")
    return Check("runtime.rc_ranges", PASS, ", ".join(said))


def check_modes(v: VehicleFacts) -> Check:
    needed = {"MANUAL": ARDUROVER_MODES["MANUAL"], "HOLD": ARDUROVER_MODES["HOLD"]}
    if v.modes is None:
        return Check("runtime.modes", PASS, "the vehicle sent no complete mode list (AVAILABLE_MODES); ArduRover "
                     "always has MANUAL (0) and HOLD (4), and the runtime confirms each mode it asks for")
    absent = [name for name, number in needed.items() if number not in v.modes]
    if absent:
        return Check("runtime.modes", FAIL, f"the vehicle has no {' and no '.join(absent)}: the runtime steers in "
                     "MANUAL and stops in HOLD", "fly an ArduRover build with both modes")
    return Check("runtime.modes", PASS, f"MANUAL and HOLD among the vehicle's {len(v.modes)} modes")


def check_cruise_throttle(v: VehicleFacts, e: Expectations) -> Check:
    """The throttle the cruise PWM asks, as ``pwm_to_angle_dz_trim`` reads it past the dead zone
    (libraries/RC_Channel/RC_Channel.cpp), against MOT_THR_MAX in % (AP_MotorsUGV)."""
    rc = e.pwm + (0.0,) if e.pwm is not None else rc_channel(v.params, e.throttle_channel)
    what = f"cruise throttle {e.cruise_throttle:g} ({e.cruise_throttle_source})"
    if rc is None or not rc[0] < rc[1] < rc[2]:
        return Check("runtime.cruise_throttle", WARN, f"{what}: RC{e.throttle_channel}'s range is unknown, so its "
                     "effect is too")
    lo, trim, hi, dz = rc
    pwm = normalised_to_pwm(e.cruise_throttle, lo, trim, hi)
    if pwm - trim <= dz:
        return Check("runtime.cruise_throttle", FAIL, f"{what} → {pwm} µs lies inside RC{e.throttle_channel}'s "
                     f"dead zone ({trim:g} ± {dz:g} µs): the motor stays at idle",
                     f"a cruise throttle above {dz / (hi - trim):.2f} (--cruise-throttle or the profile's)")
    percent = 100.0 * (pwm - trim - dz) / (hi - trim - dz)
    limit = v.params.get("MOT_THR_MAX")
    if limit is not None and percent > limit:
        return Check("runtime.cruise_throttle", WARN, f"{what} → {pwm} µs asks {percent:.0f} % throttle; "
                     f"MOT_THR_MAX caps it at {limit:g} %", "a lower cruise throttle, or a higher MOT_THR_MAX")
    return Check("runtime.cruise_throttle", PASS, f"{what} → {pwm} µs, {percent:.0f} % of the motor's range"
                 + (f" (MOT_THR_MAX {limit:g} %)" if limit is not None else ""))


def check_profile(e: Expectations) -> Check:
    prof = e.profile
    (k_lo, k_hi), (t_lo, t_hi) = C.TRAINED_RUDDER_GAIN_PER_M, C.TRAINED_YAW_TIME_CONSTANT_S
    outside = []
    if not k_lo <= prof.rudder_gain_per_m <= k_hi:
        outside.append(f"K {prof.rudder_gain_per_m:.2f} /(m·rad) (trained {k_lo:g}–{k_hi:g})")
    if not t_lo <= prof.yaw_time_constant_s <= t_hi:
        outside.append(f"T {prof.yaw_time_constant_s:.2f} s (trained {t_lo:g}–{t_hi:g})")
    name = f"{prof.name} " if prof.name else ""
    if outside:
        return Check("profile", WARN, f"profile {name}: {', '.join(outside)}: the policies never steered a hull "
                     "like it", "fly it in open water first; consider retraining on its hull")
    return Check("profile", PASS, f"profile {name}({prof.describe()}): within the hulls the policies were trained on")


# --------------------------------------------------------------------------- radar and policies
def check_radar(r: RadarFacts, policies: PolicyFacts | None) -> Check:
    """Against the policies' control rate and trained beam count (when they loaded), else the
    radar rule alone and Table 1's beam count."""
    period = policies.control_period_s if policies and policies.control_period_s else None
    beams = policies.radar_beams if policies and policies.radar_beams else C.RADAR_BEAMS
    if r.scans == 0:
        bad = f" ({r.malformed} malformed: {r.last_error})" if r.malformed else ""
        return Check("radar", FAIL, f"no radar scan on {r.key!r} within {r.waited_s:.1f} s{bad}; the runtime stops "
                     "the boat when its radar is stale", "start the radar driver; check --zenoh-connect and --radar-key")
    if r.rate_hz is not None and r.rate_hz < 1.0 / RADAR_STALE_S:
        return Check("radar", FAIL, f"{r.rate_hz:.1f} scans/s on {r.key!r}: slower than one per {RADAR_STALE_S:g} s, "
                     "so the runtime is blind between scans", "the radar must publish at 1 Hz or faster")
    rate = f"{r.rate_hz:.1f} scans/s" if r.rate_hz is not None else f"{r.scans} scan(s)"
    counts = "/".join(str(n) for n in r.beam_counts)
    if r.rate_hz is not None and period is not None and r.rate_hz < 1.0 / period:
        return Check("radar", WARN, f"{rate} on {r.key!r}: below the control rate ({1 / period:g} Hz), so ticks reuse "
                     "scans and obstacles are seen late", f"publish at {1 / period:g} Hz or faster")
    if r.beam_counts != (beams,):
        return Check("radar", WARN, f"{rate}, {counts} beams on {r.key!r}: the avoidance policy was trained on "
                     f"{beams} (the encoder draws any count)")
    return Check("radar", PASS, f"{rate}, {counts} beams on {r.key!r}"
                 + (f" ({r.malformed} malformed)" if r.malformed else ""))


def check_policies(p: PolicyFacts) -> Check:
    if p.error is not None:
        return Check("policies", FAIL, p.error, "use the models folder export/to_onnx.py wrote (--models)")
    return Check("policies", PASS, f"{', '.join(p.modules)} from {p.models_dir}: loaded, contract checked "
                 f"(control period {p.control_period_s:g} s)")


# --------------------------------------------------------------------------- the table
def vehicle_checks(v: VehicleFacts, e: Expectations) -> list[Check]:
    """The vehicle's checks; only those MAVSDK answers alike for any firmware when it is not
    ArduPilot (another firmware's parameters mean other things)."""
    found = check_found(v)
    if not v.found:
        return [found]
    firmware = check_firmware(v)
    position = [check_gps(v), check_global_position(v), check_home(v), check_armable(v)]
    if v.autopilot != "ardupilot":
        return [found, firmware, check_system_id(v, e), *position]
    return [found, check_boat(v), firmware, check_system_id(v, e), *position, check_gcs_sysid(v, e),
            check_override_timeout(v, e), check_rc_options(v), check_safety_pilot(v, e), check_gcs_failsafe(v),
            check_fence(v), check_ekf_failsafe(v), check_battery_failsafe(v), check_rc_ranges(v, e), check_modes(v),
            check_cruise_throttle(v, e)]


def run_checks(vehicle: VehicleFacts | None, e: Expectations, radar: RadarFacts | None = None,
               policies: PolicyFacts | None = None) -> list[Check]:
    """Every check that the given facts allow, in table order (vehicle, position, runtime, profile,
    radar, policies); ``vehicle`` None with :attr:`Expectations.vehicle_checks_skipped` says why."""
    if vehicle is None:
        checks = [Check("vehicle.found", WARN, f"vehicle not checked: {e.vehicle_checks_skipped}")]
    else:
        checks = vehicle_checks(vehicle, e)
    if e.profile is not None:
        checks.append(check_profile(e))
    if radar is not None:
        checks.append(check_radar(radar, policies))
    if policies is not None:
        checks.append(check_policies(policies))
    return checks


def recommended_changes(v: VehicleFacts, e: Expectations) -> list[ParamChange]:
    """The parameters that make the vehicle pass what a parameter can fix (``--fix``)."""
    if not v.found or v.autopilot != "ardupilot":
        return []
    p, out = v.params, []
    name = gcs_sysid_param(p)
    if name in p and int(p[name]) != e.source_system:
        out.append(ParamChange(name, p[name], float(e.source_system), "ArduRover takes RC overrides only from it"))
    timeout = p.get(OVERRIDE_TIMEOUT_PARAM)
    if timeout is not None and not 0 < timeout <= OVERRIDE_TIMEOUT_ADVISED_S:
        out.append(ParamChange(OVERRIDE_TIMEOUT_PARAM, timeout, OVERRIDE_TIMEOUT_ADVISED_S,
                               "a link cut carries the last rudder this long"))
    if "FS_GCS_ENABLE" in p and int(p["FS_GCS_ENABLE"]) == 0:
        out.append(ParamChange("FS_GCS_ENABLE", p["FS_GCS_ENABLE"], 1.0, "act when the runtime's link is cut"))
    if "FS_ACTION" in p and int(p["FS_ACTION"]) not in FS_ACTIONS_THAT_STOP:
        out.append(ParamChange("FS_ACTION", p["FS_ACTION"], float(FS_ACTION_ADVISED), "HOLD: stop where it is"))
    return out


def verdict(checks: list[Check], strict: bool = False) -> tuple[bool, list[Check]]:
    """(ready, the checks that stand in the way): fails, and warnings (unknowns too) with ``strict``."""
    blocking = [c for c in checks if c.level == FAIL or (strict and c.level in CAUTIONS)]
    return not blocking, blocking
