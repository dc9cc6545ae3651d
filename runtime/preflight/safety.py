"""The preflight's checks of ArduRover's own safety features: the GCS failsafe, the safety
pilot's override switch, RC_OPTIONS, the geofence, the EKF and battery failsafes. Pure functions
of :class:`VehicleFacts`, like :mod:`runtime.preflight.checks` (which runs them); each names the
ArduPilot source that gives its parameters their meaning.
"""

from __future__ import annotations

from runtime.preflight.facts import FAIL, PASS, UNKNOWN, WARN, Check, Expectations, VehicleFacts

FS_ACTIONS = {0: "nothing", 1: "RTL (else HOLD)", 2: "HOLD", 3: "SmartRTL (else RTL, else HOLD)",
              4: "SmartRTL (else HOLD)", 5: "disarm", 6: "LOITER (else HOLD)"}
"""ArduRover's FailsafeAction (FS_ACTION, FENCE_ACTION): what ``Rover::failsafe_trigger``
(Rover/failsafe.cpp) and ``Rover::fence_check`` (Rover/fence.cpp) do for each value, with
their fall-backs; 0 is "Report Only" for the fence; values in Rover/Parameters.cpp and
libraries/AC_Fence/AC_Fence.cpp."""
FS_ACTIONS_THAT_STOP = (2, 5, 6)
"""Failsafe actions that stop the boat where it is (the others drive it home on their own)."""
BATT_FS_ACTIONS = {0: "nothing", 1: "RTL (else HOLD)", 2: "HOLD", 3: "SmartRTL (else RTL, else HOLD)",
                   4: "SmartRTL (else HOLD)", 5: "disarm"}
"""BATT_FS_LOW_ACT / BATT_FS_CRT_ACT for Rover (libraries/AP_BattMonitor/AP_BattMonitor_Params.cpp),
as ``Rover::handle_battery_failsafe`` (Rover/failsafe.cpp) carries them out."""
FENCE_TYPE_CIRCLE, FENCE_TYPE_POLYGON = 2, 4
"""FENCE_TYPE bits a Rover has (libraries/AC_Fence/AC_Fence.cpp): 1 circle centred on home
(FENCE_RADIUS), 2 inclusion/exclusion circles and polygons uploaded as a fence mission."""
FENCE_GIVE_UP_DISTANCE_M = 100.0
"""AC_FENCE_GIVE_UP_DISTANCE: more than this outside the fence ArduRover holds instead (Rover/fence.cpp)."""
FS_EKF_ACTIONS = {0: "nothing (disabled)", 1: "HOLD", 2: "a report only"}
"""FS_EKF_ACTION (Rover/defines.h ``fs_ekf_action``, Rover/Parameters.cpp)."""
FS_EKF_THRESH_RELAXED = 1.0
"""The most relaxed FS_EKF_THRESH ArduRover lists (0.6 strict, 0.8 default, 1.0 relaxed)."""
RC_AUX_OVERRIDE_ENABLE = 46
"""RCn_OPTION 46, RC_OVERRIDE_ENABLE (libraries/RC_Channel/RC_Channel.cpp)."""
RC_CHANNELS = 16
RC_OPTIONS_IGNORE_OVERRIDES = 1 << 1
"""RC_OPTIONS bit 1, "Ignore MAVLink Overrides" (libraries/RC_Channel/RC_Channels_VarInfo.h)."""
FS_ACTION_ADVISED = 2
FS_REACTION_MAX_S = 10.0
"""The longest FS_GCS_TIMEOUT + FS_TIMEOUT passed without a warning: 20 m at 2 m/s."""


def check_gcs_failsafe(v: VehicleFacts) -> Check:
    """ArduRover's GCS failsafe (Rover/Rover.cpp ``gcs_failsafe_check``, Rover/failsafe.cpp
    ``failsafe_trigger``): off with FS_GCS_ENABLE 0 (its default); otherwise, once a heartbeat
    from MAV_GCS_SYSID has been seen, no heartbeat for FS_GCS_TIMEOUT s starts it, and FS_TIMEOUT
    s later it clears the RC overrides and does FS_ACTION (not while in HOLD or RTL). FS_GCS_ENABLE
    2 goes on with a mission in AUTO, and is 1 in MANUAL, where the runtime steers."""
    p = v.params
    enable, action = p.get("FS_GCS_ENABLE"), p.get("FS_ACTION")
    fix = f"set FS_GCS_ENABLE 1 and FS_ACTION {FS_ACTION_ADVISED} (HOLD) (--fix)"
    if enable is None or action is None:
        return Check("runtime.gcs_failsafe", WARN, "FS_GCS_ENABLE / FS_ACTION not reported", fix)
    if int(enable) == 0:
        return Check("runtime.gcs_failsafe", WARN, "the GCS failsafe is off (FS_GCS_ENABLE 0): after a link cut the "
                     "overrides lapse and the boat stays in MANUAL on the RC receiver; nothing stops it", fix)
    name = FS_ACTIONS.get(int(action), f"unknown ({int(action)})")
    if int(action) not in FS_ACTIONS_THAT_STOP:
        return Check("runtime.gcs_failsafe", WARN, f"on a link cut ArduRover does {name} (FS_ACTION {int(action)}): "
                     "it does not stop the boat where it is; RTL drives home straight across the buoys",
                     f"set FS_ACTION {FS_ACTION_ADVISED} (HOLD) (--fix)")
    reaction = p.get("FS_GCS_TIMEOUT", 0.0) + p.get("FS_TIMEOUT", 0.0)
    if reaction > FS_REACTION_MAX_S:
        return Check("runtime.gcs_failsafe", WARN, f"{name} only {reaction:g} s after the last message "
                     f"(FS_GCS_TIMEOUT + FS_TIMEOUT): at 2 m/s the boat runs {2 * reaction:.0f} m meanwhile",
                     f"FS_GCS_TIMEOUT + FS_TIMEOUT ≤ {FS_REACTION_MAX_S:g} s")
    return Check("runtime.gcs_failsafe", PASS, f"on a link cut: {name} after {reaction:g} s "
                 "(FS_GCS_TIMEOUT + FS_TIMEOUT)")


def check_rc_options(v: VehicleFacts) -> Check:
    """RC_OPTIONS bit 1 makes ArduPilot ignore every RC override (``RC_Channel::update``,
    libraries/RC_Channel/RC_Channel.cpp; bits in RC_Channels_VarInfo.h)."""
    options = v.params.get("RC_OPTIONS")
    if options is None:
        return Check("runtime.rc_options", UNKNOWN, "RC_OPTIONS not reported: whether the vehicle ignores MAVLink "
                     "RC overrides (bit 1) is unknown")
    if int(options) & RC_OPTIONS_IGNORE_OVERRIDES:
        return Check("runtime.rc_options", FAIL, f"RC_OPTIONS {int(options)} has bit 1 (Ignore MAVLink Overrides): "
                     "ArduRover ignores every override the runtime sends",
                     f"clear bit 1: set RC_OPTIONS {int(options) & ~RC_OPTIONS_IGNORE_OVERRIDES}")
    return Check("runtime.rc_options", PASS, f"RC_OPTIONS {int(options)}: MAVLink RC overrides are not ignored")


def override_switches(params: dict) -> list[int]:
    """The RC channels whose RCn_OPTION is 46 (RC override enable)."""
    return [ch for ch in range(1, RC_CHANNELS + 1) if int(params.get(f"RC{ch}_OPTION", 0)) == RC_AUX_OVERRIDE_ENABLE]


def check_safety_pilot(v: VehicleFacts, e: Expectations) -> Check:
    """A transmitter switch that cuts the runtime's overrides: RCn_OPTION 46. Switch low
    (under 1200 µs) disables GCS overrides, high (over 1800 µs) enables them, the middle leaves
    them as they are; the position at boot is applied too (``do_aux_function_rc_override_enable``
    and ``init_aux_function`` in libraries/RC_Channel/RC_Channel.cpp; thresholds in
    RC_Channel.h)."""
    if not any(f"RC{ch}_OPTION" in v.params for ch in range(1, RC_CHANNELS + 1)):
        return Check("runtime.safety_pilot", UNKNOWN, "RCn_OPTION not reported: whether a transmitter switch can cut "
                     "the runtime's overrides (RC option 46) is unknown")
    switches = override_switches(v.params)
    if not switches:
        return Check("runtime.safety_pilot", WARN, "no RC override-enable switch (no RCn_OPTION is 46): a safety pilot "
                     "cannot cut the runtime's overrides from the transmitter, only change mode",
                     "put RC option 46 on a free two-position switch channel, e.g. RC7_OPTION 46 (low cuts the "
                     "overrides, high allows them)")
    steered = [ch for ch in switches if ch in (e.steering_channel, e.throttle_channel)]
    if steered:
        return Check("runtime.safety_pilot", WARN, f"RC{steered[0]}_OPTION 46 is on a channel the runtime steers with "
                     f"(steering {e.steering_channel}, throttle {e.throttle_channel}): the runtime's own override "
                     "moves that switch", f"move option 46 to a free switch channel; set RC{steered[0]}_OPTION 0")
    names = ", ".join(f"RC{ch}_OPTION 46" for ch in switches)
    return Check("runtime.safety_pilot", PASS, f"{names}: the switch on channel {switches[0]} cuts the runtime's "
                 "overrides when low (under 1200 µs) and allows them when high (over 1800 µs)")


# --------------------------------------------------------------------------- ArduRover's own failsafes
def check_fence(v: VehicleFacts) -> Check:
    """ArduRover's geofence: FENCE_ENABLE, FENCE_TYPE (bit 1 circle round home of FENCE_RADIUS m,
    bit 2 uploaded polygons and circles), FENCE_MARGIN (libraries/AC_Fence/AC_Fence.cpp). On a
    breach while armed, in any mode, ``Rover::fence_check`` (Rover/fence.cpp) does FENCE_ACTION
    (0 reports only), or HOLD when more than 100 m outside: a mode the runtime did not ask for,
    in which the vehicle ignores its overrides."""
    p = v.params
    enable, ftype, action = p.get("FENCE_ENABLE"), p.get("FENCE_TYPE"), p.get("FENCE_ACTION")
    fix = ("set FENCE_ENABLE 1, FENCE_TYPE 2 (a circle round home), FENCE_RADIUS beyond the mission and "
           "FENCE_ACTION 2 (HOLD)")
    if enable is None or ftype is None or action is None:
        return Check("failsafe.fence", UNKNOWN, "FENCE_ENABLE / FENCE_TYPE / FENCE_ACTION not reported: a firmware "
                     "built without the fence?", fix)
    if int(enable) == 0:
        return Check("failsafe.fence", WARN, "no geofence (FENCE_ENABLE 0): nothing on the vehicle keeps the boat "
                     "inside its area if the runtime or its link goes wrong", fix)
    kinds = []
    if int(ftype) & FENCE_TYPE_CIRCLE:
        kinds.append(f"a {p.get('FENCE_RADIUS', float('nan')):g} m circle round home")
    if int(ftype) & FENCE_TYPE_POLYGON:
        kinds.append("the uploaded polygons and circles")
    if not kinds:
        return Check("failsafe.fence", WARN, f"FENCE_ENABLE 1 but FENCE_TYPE {int(ftype)} has neither a circle (2) "
                     "nor polygons (4): no fence a boat can breach", fix)
    if int(action) == 0:
        return Check("failsafe.fence", WARN, f"fence: {' and '.join(kinds)}, but FENCE_ACTION 0 only reports a "
                     "breach: the boat drives on", "set FENCE_ACTION 2 (HOLD)")
    radius, margin = p.get("FENCE_RADIUS"), p.get("FENCE_MARGIN")
    if int(ftype) & FENCE_TYPE_CIRCLE and radius is not None and margin is not None and radius < margin:
        return Check("failsafe.fence", WARN, f"FENCE_RADIUS {radius:g} m is less than FENCE_MARGIN {margin:g} m: "
                     "ArduRover's pre-arm check refuses it (\"Circle FENCE_MARGIN is greater than FENCE_RADIUS\")",
                     "a FENCE_RADIUS larger than FENCE_MARGIN")
    name = FS_ACTIONS.get(int(action), f"unknown action {int(action)}")
    polygon = " (polygons only count once uploaded: the preflight cannot see them)" if not int(ftype) & \
        FENCE_TYPE_CIRCLE else ""
    return Check("failsafe.fence", PASS, f"fence: {' and '.join(kinds)}{polygon}; on a breach ArduRover does {name} "
                 f"(FENCE_ACTION {int(action)}; HOLD beyond {FENCE_GIVE_UP_DISTANCE_M:g} m outside), a mode that "
                 "takes the boat from the runtime")


def check_ekf_failsafe(v: VehicleFacts) -> Check:
    """ArduRover's EKF failsafe (Rover/ekf_check.cpp): while armed, 1 s of two of the compass,
    velocity and position variances at or over FS_EKF_THRESH (0 or less: off), or no good
    position, starts it; it says "EKF failsafe!" and, only in a mode that needs a position (not
    MANUAL, where the runtime steers, nor HOLD), does FS_EKF_ACTION: 0 nothing, 1 HOLD, 2 report
    only (Rover/defines.h)."""
    p = v.params
    action, thresh = p.get("FS_EKF_ACTION"), p.get("FS_EKF_THRESH")
    if action is None or thresh is None:
        return Check("failsafe.ekf", UNKNOWN, "FS_EKF_ACTION / FS_EKF_THRESH not reported")
    if thresh <= 0:
        return Check("failsafe.ekf", WARN, f"the EKF check is off (FS_EKF_THRESH {thresh:g}): a bad position is "
                     "never flagged", "set FS_EKF_THRESH 0.8 (ArduRover's default)")
    name = FS_EKF_ACTIONS.get(int(action), f"unknown action {int(action)}")
    if int(action) != 1:
        return Check("failsafe.ekf", WARN, f"on a bad EKF ArduRover does {name} (FS_EKF_ACTION {int(action)}): after "
                     "another failsafe's RTL or LOITER the boat drives on a position it cannot trust",
                     "set FS_EKF_ACTION 1 (HOLD)")
    if thresh > FS_EKF_THRESH_RELAXED:
        return Check("failsafe.ekf", WARN, f"FS_EKF_THRESH {thresh:g} is looser than ArduRover's relaxed 1.0: a bad "
                     "position is flagged late", "set FS_EKF_THRESH 0.8 (ArduRover's default)")
    return Check("failsafe.ekf", PASS, f"HOLD on a bad EKF (variances over {thresh:g}) in the modes that need a "
                 "position; in MANUAL, where the runtime steers, it only reports (\"EKF failsafe!\")")


def check_battery_failsafe(v: VehicleFacts) -> Check:
    """ArduRover's battery failsafe on the first monitor (libraries/AP_BattMonitor/AP_BattMonitor_Params.cpp,
    ``update_failsafes`` in AP_BattMonitor_Backend.cpp): BATT_MONITOR 0 is none; a low failsafe
    below BATT_LOW_VOLT or a critical one below BATT_CRT_VOLT, each for BATT_LOW_TIMER s (0 V or
    0 s: off; where the firmware has BATT_CRT_TIMER, the critical voltage waits that many ms
    instead, 0 off), or under BATT_LOW_MAH / BATT_CRT_MAH left (0: off), each doing its
    BATT_FS_LOW_ACT / BATT_FS_CRT_ACT (Rover/failsafe.cpp ``handle_battery_failsafe``)."""
    p = v.params
    monitor = p.get("BATT_MONITOR")
    if monitor is None:
        return Check("failsafe.battery", UNKNOWN, "BATT_MONITOR not reported")
    fix = "set BATT_LOW_VOLT (or BATT_LOW_MAH) for this battery and BATT_FS_LOW_ACT 2 (HOLD)"
    if int(monitor) == 0:
        return Check("failsafe.battery", WARN, "no battery monitor (BATT_MONITOR 0): the autopilot cannot see the "
                     "battery run down, so it has no battery failsafe", "set BATT_MONITOR for the power module, then "
                     + fix.removeprefix("set "))
    low_timer = p.get("BATT_LOW_TIMER", 10.0)
    timers = {"low": low_timer, "critical": p.get("BATT_CRT_TIMER", 1.0) if "BATT_CRT_TIMER" in p else low_timer}
    stages = []
    for stage, volt, mah, act in (("low", "BATT_LOW_VOLT", "BATT_LOW_MAH", "BATT_FS_LOW_ACT"),
                                  ("critical", "BATT_CRT_VOLT", "BATT_CRT_MAH", "BATT_FS_CRT_ACT")):
        triggers = []
        if p.get(volt, 0.0) > 0 and timers[stage] > 0:
            triggers.append(f"below {p[volt]:g} V")
        if p.get(mah, 0.0) > 0:
            triggers.append(f"under {p[mah]:g} mAh left")
        if triggers:
            stages.append((stage, " or ".join(triggers), int(p.get(act, 0)), act))
    if not stages:
        timed_out = " (a voltage level is set, but its timer is 0: off)" if any(
            p.get(n, 0.0) > 0 for n in ("BATT_LOW_VOLT", "BATT_CRT_VOLT")) else ""
        return Check("failsafe.battery", WARN, f"the battery is monitored (BATT_MONITOR {int(monitor)}) but no failsafe "
                     f"level is set{timed_out}: a flat battery stops the boat wherever it is",
                     fix + ("; BATT_LOW_TIMER 10" if timed_out else ""))
    if all(action == 0 for *_, action, _name in stages):
        return Check("failsafe.battery", WARN, "a low battery is only reported: "
                     + "; ".join(f"{stage} {when}: {name} 0" for stage, when, _a, name in stages),
                     "set BATT_FS_LOW_ACT 2 (HOLD)")
    said = "; ".join(f"{stage} ({when}): {BATT_FS_ACTIONS.get(a, f'unknown action {a}')} ({name} {a})"
                     for stage, when, a, name in stages)
    return Check("failsafe.battery", PASS, f"{said}: ArduRover's action takes the boat from the runtime")
