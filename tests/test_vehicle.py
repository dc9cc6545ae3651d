"""Vehicle profiles (runtime/vehicle.py) and the steering identification (runtime/identify.py):
the fit checked against a first-order yaw response integrated here in closed form, the
profile file's errors, and the rudder-filter rule by hand."""

import math

import numpy as np
import pytest

from runtime.identify import SteeringIdentifier, effective_rudder, fit_nomoto, resample
from runtime.vehicle import (MIN_STEERING_LAG_S, VehicleProfile, VehicleProfileError, load_profile,
                             profile_from_dict, save_profile)


def first_order_response(k_gain, t_s, speed, rudder, dt_s, r0=0.0):
    """r at each step of a Nomoto boat, the rudder held over each step: the exact solution
    r(t) = K·u·δ + (r0 − K·u·δ)·e^(−t/T) chained step by step (T = 0: r = K·u·δ at once)."""
    r = [r0]
    for u, d in zip(speed[:-1], rudder[:-1]):
        target = k_gain * u * d
        r.append(target if t_s == 0 else target + (r[-1] - target) * math.exp(-dt_s / t_s))
    return np.array(r)


def zigzag_rudder(n, every, amplitude=0.4):
    return np.array([amplitude * (1 if (k // every) % 2 == 0 else -1) for k in range(n)])


@pytest.mark.parametrize("k_gain,t_s", [(0.35, 0.8), (0.71, 0.0), (0.5, 1.5), (0.2, 0.3)])
def test_the_fit_recovers_k_and_t_of_a_first_order_boat(k_gain, t_s):
    dt = 0.1
    rudder = zigzag_rudder(400, 23)
    speed = 2.0 + 0.2 * np.sin(np.arange(400) * 0.05)
    r = first_order_response(k_gain, t_s, speed, rudder, dt)
    fit = fit_nomoto(dt, r, speed, rudder)
    assert fit.rudder_gain_per_m == pytest.approx(k_gain, rel=0.02)
    assert fit.yaw_time_constant_s == pytest.approx(t_s, abs=0.03)
    assert fit.r_squared > 0.999


def test_the_fit_stands_noise_and_says_how_well_it_explains_the_boat():
    rng = np.random.default_rng(3)
    dt, rudder, speed = 0.1, zigzag_rudder(600, 31), np.full(600, 2.0)
    r = first_order_response(0.4, 0.6, speed, rudder, dt) + rng.normal(0.0, 0.02, 600)
    fit = fit_nomoto(dt, r, speed, rudder)
    assert fit.rudder_gain_per_m == pytest.approx(0.4, rel=0.05)
    assert fit.yaw_time_constant_s == pytest.approx(0.6, abs=0.1)
    assert fit.residual_rms_rps == pytest.approx(0.02, rel=0.2)
    unrelated = fit_nomoto(dt, rng.normal(0.0, 0.3, 600), speed, rudder)
    assert unrelated.r_squared < 0.1


def test_resample_holds_a_command_and_interpolates_a_measurement():
    grid, held = resample([0.0, 0.25, 0.5], [1.0, 2.0, 3.0], 0.1, hold=True)
    assert np.allclose(grid, [0.0, 0.1, 0.2, 0.3, 0.4, 0.5])
    assert np.allclose(held, [1, 1, 1, 2, 2, 3])
    _, lin = resample([0.0, 0.5], [0.0, 1.0], 0.1)
    assert np.allclose(lin, [0.0, 0.2, 0.4, 0.6, 0.8, 1.0])


def test_the_online_identifier_waits_for_enough_rudder_and_joins_runs_across_gaps():
    ident = SteeringIdentifier(0.2, min_samples=50)
    rudder = zigzag_rudder(120, 7, amplitude=0.3)
    r = first_order_response(0.5, 0.4, np.full(120, 2.0), rudder, 0.2)
    for k in range(30):                                  # straight: nothing to learn from
        ident.add(0.2 * k, 0.0, 2.0, 0.0)
    assert ident.estimate() is None
    t = 6.0
    for k in range(120):
        if k == 60:
            ident.add(t, r[k], 2.0, None)                # a tick no module steered: the run breaks
            t += 5.0
        ident.add(t, r[k], 2.0, rudder[k])
        t += 0.2
    fit = ident.estimate()
    assert fit is not None and fit.rudder_gain_per_m == pytest.approx(0.5, rel=0.03)
    assert fit.yaw_time_constant_s == pytest.approx(0.4, abs=0.05)


def test_the_identifier_waits_until_the_boat_has_answered_the_rudder():
    """A straight run from rest, then a hard turn begins: the first ticks of it show the
    rudder but hardly the yaw rate (here one tick of transport delay, as ArduRover's). Fitted
    then, the yaw lag is anyone's guess (0.8 s below for a boat of 0.05 s + 0.2 s delay); the
    identifier waits until the turn is settle_s old."""
    rng = np.random.default_rng(1)

    def flown(turn_ticks, **kw):
        n = 49 + turn_ticks
        rudder = np.concatenate([0.02 * np.sin(np.arange(49) * 0.3), np.full(turn_ticks, -1.0)])
        speed = np.linspace(0.6, 2.0, n)
        r = first_order_response(0.75, 0.05, speed, np.concatenate([[0.0], rudder[:-1]]), 0.2)
        ident = SteeringIdentifier(0.2, **kw)
        for k in range(n):
            ident.add(0.2 * k, r[k] + rng.normal(0.0, 0.003), speed[k], rudder[k])
        return ident.estimate()

    hasty = flown(5, settle_s=0.0)
    assert hasty is not None and hasty.yaw_time_constant_s >= 0.6      # taken as the turn begins
    assert flown(5) is None and flown(10) is None                     # 1 s and 2 s of the turn: wait
    fit = flown(15)                                                    # 3 s: the delay reads as lag
    assert fit.rudder_gain_per_m == pytest.approx(0.75, rel=0.1)
    assert 0.2 <= fit.yaw_time_constant_s <= 0.45


def test_a_dead_zone_is_allowed_for_or_it_hides_the_boat():
    """ArduRover ignores steering within RCn_DZ (30 µs of 500: 6 %) of trim: small rudders do
    nothing. Fed the rudder commanded, an identifier that knows the dead zone recovers K and T;
    one that does not reads the boat as stiffer-nosed than it is."""
    dz = 0.06
    assert effective_rudder(0.05, dz) == 0.0                                   # inside: no rudder
    assert effective_rudder(-math.pi / 2, dz) == pytest.approx(-math.pi / 2)  # full stays full
    assert effective_rudder(0.5, dz) == pytest.approx((0.5 - 0.06 * math.pi / 2) / 0.94)
    rng = np.random.default_rng(7)
    commanded = np.repeat(rng.uniform(-0.3, 0.3, 40), 5)                     # many small rudders
    r = first_order_response(0.35, 0.8, np.full(commanded.size, 2.0), effective_rudder(commanded, dz), 0.2)
    knows, ignores = SteeringIdentifier(0.2, dead_zone=dz), SteeringIdentifier(0.2, min_r_squared=0.0)
    for k, (rk, dk) in enumerate(zip(r, commanded)):
        knows.add(0.2 * k, rk, 2.0, dk)
        ignores.add(0.2 * k, rk, 2.0, dk)
    fit = knows.estimate()
    assert fit.rudder_gain_per_m == pytest.approx(0.35, rel=0.03) and fit.yaw_time_constant_s == pytest.approx(0.8, abs=0.05)
    assert ignores.estimate().r_squared < fit.r_squared


def test_the_rudder_filter_tops_the_hull_lag_up_to_the_minimum():
    assert MIN_STEERING_LAG_S == 0.6
    assert VehicleProfile(0.7, 0.0).rudder_filter_s == pytest.approx(0.6)
    assert VehicleProfile(0.4, 0.25).rudder_filter_s == pytest.approx(0.35)
    assert VehicleProfile(0.35, 0.8).rudder_filter_s == 0.0
    assert VehicleProfile(0.35, 1.5).steering_lag_s == 1.5


def test_a_profile_survives_the_file_and_bad_files_say_why(tmp_path):
    p = VehicleProfile(0.74, 0.05, cruise_throttle=0.1, cruise_speed_mps=1.98, name="SITL", measured="by hand")
    save_profile(p, tmp_path / "v.yaml")
    assert load_profile(tmp_path / "v.yaml") == p
    with pytest.raises(VehicleProfileError, match="cannot read"):
        load_profile(tmp_path / "missing.yaml")
    (tmp_path / "bad.yaml").write_text("rudder_gain_per_m: [1\n")
    with pytest.raises(VehicleProfileError, match="not valid YAML"):
        load_profile(tmp_path / "bad.yaml")
    with pytest.raises(VehicleProfileError, match="yaw_time_constant_s is missing"):
        profile_from_dict({"rudder_gain_per_m": 0.5})
    with pytest.raises(VehicleProfileError, match="unknown key"):
        profile_from_dict({"rudder_gain_per_m": 0.5, "yaw_time_constant_s": 0.1, "nomoto": 1})
    with pytest.raises(VehicleProfileError, match=r"cruise_throttle = 2"):
        profile_from_dict({"rudder_gain_per_m": 0.5, "yaw_time_constant_s": 0.1, "cruise_throttle": 2})
    with pytest.raises(VehicleProfileError, match="expected a mapping"):
        profile_from_dict([1, 2])


@pytest.mark.slow
def test_the_bare_command_flies_a_stiff_lag_free_hull_by_identifying_it():
    """ArduRover's SITL motorboat in our hull model's terms (K 0.71, T 0): with the defaults
    set for the training hull the boat swings and runs over a buoy (so this test can fail);
    identified in flight, the rudder filter goes to 0.6 s and the mission completes clear."""
    from runtime.decide import MissionPlan
    from runtime.policy import load_policies
    from sitl import vessel as V
    from sitl.closed_loop import fly

    plan = MissionPlan.of([(0.0, 60.0), (50.0, 90.0)], (0.0, 0.0))
    policies = load_policies()
    stiff = V.VesselParams(wind_speed_mps=1.0, wind_direction_rad=0.0).replace(yaw_time_constant_s=0.0,
                                                                                rudder_gain_per_m=0.71)
    untold = fly(plan, policies, params=stiff, max_time_s=250.0)
    assert not untold.completed or min(untold.closest_buoy_m.values()) < 1.0 or untold.keep_out_turns > 50
    bare = fly(plan, policies, params=stiff, identify_steering=True, max_time_s=250.0)
    assert bare.completed and min(bare.closest_buoy_m.values()) >= 1.0
    identified = [e for _, e in bare.events if e.startswith("steering identified")]
    assert len(identified) == 1
    filter_s = float(identified[0].split("rudder filter ")[1].split(" s")[0])
    assert MIN_STEERING_LAG_S - 0.1 <= filter_s <= MIN_STEERING_LAG_S     # the hull's T is ~0
    assert bare.keep_out_turns <= 5


def first_lap_rms_m(track, centre, radius_m, band_m=1.5):
    """Cross-track RMS |d − R| over the first full lap swept about ``centre`` from the first
    sample within ``band_m`` of the orbit (the orbit benchmark's first-lap figure)."""
    xy = np.array([(x, y) for _t, x, y, _m in track])
    e = np.hypot(xy[:, 0] - centre[0], xy[:, 1] - centre[1]) - radius_m
    i0 = int(np.flatnonzero(np.abs(e) <= band_m)[0])
    swept = np.unwrap(np.arctan2(xy[i0:, 1] - centre[1], xy[i0:, 0] - centre[0]))
    swept = np.abs(swept - swept[0])
    lap = int(np.flatnonzero(swept >= 2 * math.pi)[0])
    return float(np.sqrt(np.mean(e[i0:i0 + lap + 1] ** 2)))


@pytest.mark.slow
@pytest.mark.parametrize("t_s,k_gain", [(0.0, 0.75), (1.5, 0.35)])
def test_an_orbit_entered_before_the_identification_is_in_is_flown_clean_on_a_lag_free_and_a_slow_hull(t_s, k_gain):
    """The buoy 18 m ahead: the boat is on the orbit (~7 s) before the fit has its 10 s of
    ticks, so the interim filter flies the entry and the fit then changes the filter
    mid-orbit. Whole first lap within 0.35 m RMS on both hulls (a straight tangent entry
    alone costs about 0.25 m by this measure; a filter that jumps from none to 0.6 s
    mid-entry costs the lag-free hull 1.0 m)."""
    from runtime.decide import MissionPlan
    from runtime.policy import load_policies
    from sitl import vessel as V
    from sitl.closed_loop import fly

    centre = (0.0, 18.0)
    plan = MissionPlan.of([centre], (0.0, 0.0), laps=2, directions=["cw"])
    policies = load_policies()
    hull = V.VesselParams(wind_speed_mps=1.0, wind_direction_rad=0.0).replace(yaw_time_constant_s=t_s,
                                                                               rudder_gain_per_m=k_gain)
    bare = fly(plan, policies, params=hull, identify_steering=True, max_time_s=200.0)
    assert bare.completed
    identified_at = next(t for t, e in bare.events if e.startswith("steering identified"))
    entered_at = next(t for t, x, y, _m in bare.track if abs(math.hypot(x - centre[0], y - centre[1]) - 5.0) <= 1.5)
    assert entered_at < identified_at                     # the entry is the interim filter's
    assert first_lap_rms_m(bare.track, centre, 5.0) <= 0.35


def test_usv_runtime_refuses_a_bad_vehicle_profile_before_anything_starts(tmp_path):
    import subprocess
    import sys

    bad = tmp_path / "v.yaml"
    bad.write_text("rudder_gain_per_m: 0.5\n")
    proc = subprocess.run([sys.executable, "-m", "runtime.app", "--mission", "examples/buoys.yaml", "--vehicle",
                           str(bad), "--link", "udpin:127.0.0.1:9"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "yaw_time_constant_s is missing" in proc.stderr


def steady_cross_track_m(track, centre, radius_m, band_m=1.5):
    """d − R from half a lap to two laps after the first sample within ``band_m`` of the orbit
    (the orbit benchmark's steady window), laps counted as the angle swept about ``centre``."""
    xy = np.array([(x, y) for _t, x, y, _m in track])
    e = np.hypot(xy[:, 0] - centre[0], xy[:, 1] - centre[1]) - radius_m
    i0 = int(np.flatnonzero(np.abs(e) <= band_m)[0])
    swept = np.unwrap(np.arctan2(xy[i0:, 1] - centre[1], xy[i0:, 0] - centre[0]))
    swept = np.maximum.accumulate(np.abs(swept - swept[0]))
    a, b = int(np.flatnonzero(swept >= math.pi)[0]), int(np.flatnonzero(swept >= 4 * math.pi)[0])
    return e[i0 + a:i0 + b + 1]


@pytest.mark.slow
@pytest.mark.parametrize("sense", ["cw", "ccw"])
def test_the_radial_trim_takes_out_the_offset_of_a_boat_faster_than_the_policy_was_trained_at(sense):
    """At 2.5 m/s instead of 2.0 the circle policy alone holds a circle about 0.1 m outside the
    orbit (ArduRover's motorboat did the same, docs/vehicle.md); the trim brings the mean
    back within 0.05 m. Model figures (our hull, 1 m/s wind)."""
    from runtime.decide import DecideConfig, MissionPlan
    from runtime.policy import load_policies
    from sitl import vessel as V
    from sitl.closed_loop import fly

    centre = (0.0, 18.0)
    plan = MissionPlan.of([centre], (0.0, 0.0), laps=3, directions=[sense])
    fast = V.VesselParams(wind_speed_mps=1.0, wind_direction_rad=0.0).replace(hull_speed_mps=2.5)
    policies = load_policies()
    mean = {}
    for trim_s in (0.0, DecideConfig.orbit_trim_time_constant_s):
        f = fly(plan, policies, DecideConfig(orbit_trim_time_constant_s=trim_s), params=fast, identify_steering=True,
                max_time_s=300.0)
        assert f.completed
        mean[trim_s] = float(np.mean(steady_cross_track_m(f.track, centre, 5.0)))
    assert mean[0.0] > 0.08                               # the offset, outside the orbit
    assert abs(mean[DecideConfig.orbit_trim_time_constant_s]) < 0.05


def test_orbit_trim_flag_reaches_the_decide_unit_and_refuses_a_negative_time_constant():
    import subprocess
    import sys

    from runtime.app import build_parser
    from runtime.settings import RunSettings

    args = build_parser().parse_args(["--mission", "examples/buoys.yaml", "--orbit-trim", "0"])
    assert RunSettings.from_args(args).decide_overrides() == {"orbit_trim_time_constant_s": 0.0}
    args = build_parser().parse_args(["--mission", "examples/buoys.yaml"])
    assert RunSettings.from_args(args).decide_overrides() == {}
    proc = subprocess.run([sys.executable, "-m", "runtime.app", "--mission", "examples/buoys.yaml", "--orbit-trim",
                           "-1", "--link", "udpin:127.0.0.1:9"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "--orbit-trim: a time constant in seconds ≥ 0" in proc.stderr
