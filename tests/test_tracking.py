"""Radar target tracking (runtime/tracking/): CPA/TCPA by hand, detections from scans cast by
the world's ray-caster (sitl/radar.py, a second implementation of the scan geometry), and
the tracker's course, speed, confirmation and loss rules on targets moved here in closed
form."""

import math

import numpy as np
import pytest

from runtime import constants as C
from runtime.tracking import (BUOY, COASTING, CONFIRMED, Tracker, TrackerConfig, closest_point_of_approach, detect,
                              range_rate_mps)
from sitl.radar import beam_angles, cast_radar


# --------------------------------------------------------------------------- CPA
def test_cpa_of_a_head_on_target_offset_abeam_is_the_offset_at_the_time_it_takes_to_close():
    # target 20 m ahead (north), 3 m to the east, closing at 3 m/s
    cpa, tcpa = closest_point_of_approach((3.0, 20.0), (0.0, -3.0))
    assert cpa == pytest.approx(3.0) and tcpa == pytest.approx(20.0 / 3.0)


def test_cpa_of_a_right_angle_crossing_by_hand():
    # target 10 m east moving north at 1 m/s, own ship still: the line x = 10 passes 10 m away
    # at the moment the target is due east (t = 0); from (10, -10): closest at t = 10 s
    assert closest_point_of_approach((10.0, -10.0), (0.0, 1.0)) == pytest.approx((10.0, 10.0))
    # own ship north at 1 m/s as well, target at (10, -10) moving north-west at sqrt(2):
    # relative velocity (-1, 0): passes (0, -10) at t = 10 s
    assert closest_point_of_approach((10.0, -10.0), (-1.0, 0.0)) == pytest.approx((10.0, 10.0))


def test_an_opening_target_has_negative_tcpa_and_its_present_distance_as_cpa():
    cpa, tcpa = closest_point_of_approach((0.0, 5.0), (0.0, 1.0))
    assert tcpa == pytest.approx(-5.0) and cpa == pytest.approx(5.0)
    assert range_rate_mps((0.0, 5.0), (0.0, 1.0)) == pytest.approx(1.0)
    assert range_rate_mps((3.0, 4.0), (-3.0, -4.0)) == pytest.approx(-5.0)


def test_no_relative_motion_never_closes():
    cpa, tcpa = closest_point_of_approach((3.0, 4.0), (0.0, 0.0))
    assert cpa == pytest.approx(5.0) and tcpa == math.inf


def test_cpa_of_arrays_is_the_cpa_of_each_pair():
    # the four cases above at once, as (2, 2) arrays against the scalar answers by hand
    rel = np.array([[[3.0, 20.0], [10.0, -10.0]], [[0.0, 5.0], [3.0, 4.0]]])
    vel = np.array([[[0.0, -3.0], [0.0, 1.0]], [[0.0, 1.0], [0.0, 0.0]]])
    cpa, tcpa = closest_point_of_approach(rel, vel)
    assert cpa.shape == tcpa.shape == (2, 2)
    assert cpa == pytest.approx(np.array([[3.0, 10.0], [5.0, 5.0]]))
    assert tcpa[0] == pytest.approx([20.0 / 3.0, 10.0]) and tcpa[1, 0] == pytest.approx(-5.0)
    assert tcpa[1, 1] == math.inf


# --------------------------------------------------------------------------- detections
def cast(own_xy, heading, centres, radii, n_beams=360):
    centres = np.asarray(centres, float).reshape(1, -1, 2)
    radii = np.asarray(radii, float).reshape(1, -1)
    ranges = cast_radar(np.asarray(own_xy, float)[None], np.array([heading]), centres, radii, n_beams=n_beams)[0]
    return ranges, beam_angles(n_beams)


@pytest.mark.parametrize("heading", [0.0, 1.0, -2.5])
def test_a_hull_is_one_detection_near_its_centre_whatever_the_own_heading(heading):
    ranges, angles = cast((2.0, 3.0), heading, [(8.0, 6.0)], [C.OBSTACLE_RADIUS_M])
    dets = detect(ranges, angles, (2.0, 3.0, heading), C.RADAR_RANGE_M)
    assert len(dets) == 1 and dets[0].buoy_index is None
    assert math.dist((dets[0].x_m, dets[0].y_m), (8.0, 6.0)) < 0.3
    assert dets[0].range_m == pytest.approx(math.dist((2, 3), (8, 6)) - C.OBSTACLE_RADIUS_M, abs=0.05)


def test_returns_on_a_known_buoy_are_the_buoy_and_a_vessel_beside_it_stays_a_vessel():
    buoy, vessel = (6.0, 0.0), (6.0, 1.9)          # surfaces 0.35 m apart: one contour on the scan
    ranges, angles = cast((0.0, 0.0), 0.0, [buoy, vessel], [C.BUOY_RADIUS_M, C.OBSTACLE_RADIUS_M])
    dets = detect(ranges, angles, (0.0, 0.0, 0.0), C.RADAR_RANGE_M, buoy_xy=[buoy])
    kinds = sorted((d.buoy_index is not None) for d in dets)
    assert kinds == [False, True]
    b = next(d for d in dets if d.buoy_index == 0)
    v = next(d for d in dets if d.buoy_index is None)
    assert (b.x_m, b.y_m) == buoy                               # a known buoy is where it is known to be
    assert math.dist((v.x_m, v.y_m), vessel) < 0.4


def test_single_beam_clutter_and_invalid_ranges_detect_nothing():
    ranges = np.full(360, np.nan)
    ranges[[10, 100, 250]] = [3.0, 7.0, 5.0]                    # three isolated returns
    ranges[200] = np.inf
    assert detect(ranges, beam_angles(360), (0.0, 0.0, 0.0), C.RADAR_RANGE_M) == []


def test_a_target_across_the_first_and_last_beam_is_one_detection():
    ranges, angles = cast((0.0, 0.0), 0.0, [(6.0, 0.0)], [C.OBSTACLE_RADIUS_M])   # dead ahead: beam 0
    assert ranges[0] < C.RADAR_RANGE_M and ranges[-1] < C.RADAR_RANGE_M
    assert len(detect(ranges, angles, (0.0, 0.0, 0.0), C.RADAR_RANGE_M)) == 1


# --------------------------------------------------------------------------- tracker
def fly_target(tracker, start_xy, velocity, own=lambda t: ((0.0, 0.0), (0.0, 0.0)), seconds=10.0, period_s=0.2,
               dropped=lambda k: False, hidden=lambda k: False, buoys=(), noise_m=0.0, seed=0):
    """The target moved in closed form, scans cast at each period; the tracker fed each scan
    (``dropped``: no scan that period; ``hidden``: a scan without the target)."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(int(round(seconds / period_s)) + 1):
        t = k * period_s
        pos = np.asarray(start_xy, float) + np.asarray(velocity, float) * t
        own_xy, own_v = own(t)
        if not dropped(k):
            centres = ([] if hidden(k) else [pos]) + [b for b in buoys]
            radii = ([] if hidden(k) else [C.OBSTACLE_RADIUS_M]) + [C.BUOY_RADIUS_M] * len(buoys)
            ranges, angles = cast(own_xy, 0.0, centres, radii)
            ranges = np.where(ranges < C.RADAR_RANGE_M, ranges + rng.normal(0, noise_m, ranges.shape), ranges)
            tracker.update(t, detect(ranges, angles, (*own_xy, 0.0), C.RADAR_RANGE_M, buoy_xy=list(buoys)),
                           own_xy, C.RADAR_RANGE_M)
        out.append((t, pos, tracker.tracks(t, (*own_xy, *own_v))))
    return out


def test_a_crossing_target_is_confirmed_on_its_third_scan_with_its_course_speed_and_cpa():
    # target 8 m east, 6 m south, moving north at 1 m/s past a still own ship: CPA 8 m at t = 6 s
    history = fly_target(Tracker(), (8.0, -6.0), (0.0, 1.0), seconds=6.0)
    first = next(i for i, (_t, _p, tracks) in enumerate(history) if tracks)
    assert first == 2                                                # 3 hits of 4
    t, pos, tracks = history[-1]
    (tr,) = tracks
    assert tr.status == CONFIRMED and tr.is_vessel
    assert tr.speed_mps == pytest.approx(1.0, abs=0.1)
    assert abs(math.remainder(tr.course_rad - math.pi / 2, 2 * math.pi)) < math.radians(6)
    assert math.dist((tr.x_m, tr.y_m), pos) < 0.3
    assert tr.cpa_m == pytest.approx(8.0, abs=0.4)
    assert abs(tr.tcpa_s) < 0.8                                      # the closest point is now


def test_the_velocity_uncertainty_shrinks_as_a_track_ages_and_covers_its_error():
    # the crossing target of the test above on noisy ranges: the reported 1σ velocity uncertainty
    # falls scan by scan, and the true velocity lies within 3σ of the estimate nearly always
    inside, total = 0, 0
    for seed in range(10):
        history = fly_target(Tracker(), (8.0, -6.0), (0.0, 1.0), seconds=6.0, noise_m=0.03, seed=seed)
        sigmas = [tracks[0].velocity_sigma_mps for _t, _p, tracks in history if tracks]
        assert sigmas[0] > 1.0 and sigmas[-1] < 0.25                  # scanty at first, settled after 5 s
        assert all(b <= a + 1e-9 for a, b in zip(sigmas, sigmas[1:]))
        for _t, _p, tracks in history:
            if tracks:
                tr = tracks[0]
                inside += math.hypot(tr.vx_mps, tr.vy_mps - 1.0) < 3 * tr.velocity_sigma_mps
                total += 1
    assert inside / total > 0.9


def test_cpa_is_relative_to_a_moving_own_ship():
    # own ship north at 2 m/s from the origin; a vessel 9 m north coming south at 1 m/s, 1 m east
    own = lambda t: ((0.0, 2.0 * t), (0.0, 2.0))                     # noqa: E731
    history = fly_target(Tracker(), (1.0, 9.0), (0.0, -1.0), own=own, seconds=1.6)
    (tr,) = history[-1][2]
    t = history[-1][0]
    gap = 9.0 - 3.0 * t                                              # along-track distance left, closing at 3 m/s
    assert tr.cpa_m == pytest.approx(1.0, abs=0.4)
    assert tr.tcpa_s == pytest.approx(gap / 3.0, abs=0.4)


def test_a_target_that_leaves_the_radar_disc_keeps_a_coasting_track_and_is_dropped_later():
    cfg = TrackerConfig()
    tracker = Tracker(cfg)
    # starts 6 m east, runs east at 1 m/s: leaves the 10 m disc after about 3.3 s
    history = fly_target(tracker, (6.0, 0.0), (1.0, 0.0), seconds=3.0 + cfg.out_of_cover_coast_s + 2.0)
    by_time = {round(t, 1): tracks for t, _p, tracks in history}
    assert by_time[8.0] and by_time[8.0][0].status == COASTING          # out of range, still tracked
    assert by_time[8.0][0].x_m == pytest.approx(14.0, abs=0.8)          # predicted on, at 1 m/s
    assert history[-1][2] == []                                          # dropped at last


def test_a_target_lost_inside_the_radar_disc_is_dropped_after_the_coast_time():
    cfg = TrackerConfig()
    tracker = Tracker(cfg)
    history = fly_target(tracker, (5.0, 0.0), (0.0, 0.3), seconds=6.0, hidden=lambda k: k > 10)
    by_time = {round(t, 1): tracks for t, _p, tracks in history}
    assert by_time[2.0] and by_time[2.0][0].status in (CONFIRMED, COASTING)
    assert by_time[round(2.0 + cfg.coast_s + 0.4, 1)] == []


def test_drop_outs_and_frozen_scans_do_not_break_a_track():
    tracker = Tracker()
    # every third scan lost
    history = fly_target(tracker, (7.0, -5.0), (-0.5, 1.0), seconds=8.0, dropped=lambda k: k % 3 == 2,
                         noise_m=0.05)
    tracks = history[-1][2]
    assert len(tracks) == 1 and tracks[0].track_id == "T1"
    assert tracks[0].speed_mps == pytest.approx(math.hypot(0.5, 1.0), abs=0.15)
    # a frozen driver re-sends the last scan with its old stamp: not used again
    assert not tracker.update(tracker.last_scan_s, [], (0.0, 0.0), C.RADAR_RANGE_M)


def test_a_known_buoy_is_a_fixed_target_and_a_vessel_passing_it_keeps_one_track():
    buoy = (5.0, 2.0)
    # the vessel passes 1.6 m from the buoy's centre, moving west at 1 m/s
    history = fly_target(Tracker(buoy_ids=["B1"]), (9.0, 3.6), (-1.0, 0.0), seconds=8.0, buoys=[buoy])
    ids = {tr.track_id for _t, _p, tracks in history for tr in tracks}
    assert ids == {"B1", "T1"}
    b = next(tr for tr in history[-1][2] if tr.track_id == "B1")
    assert b.status == BUOY and (b.x_m, b.y_m) == buoy and b.speed_mps == 0.0


def test_clutter_confirms_no_track():
    rng = np.random.default_rng(3)
    tracker = Tracker()
    confirmed = 0
    for k in range(3000):                                           # 10 minutes of scans at 5 Hz
        ranges = np.full(360, C.RADAR_RANGE_M)
        spurious = rng.random(360) < 0.05
        ranges[spurious] = rng.uniform(0.5, C.RADAR_RANGE_M, spurious.sum())
        tracker.update(0.2 * k, detect(ranges, beam_angles(360), (0.0, 0.0, 0.0), C.RADAR_RANGE_M),
                       (0.0, 0.0), C.RADAR_RANGE_M)
        confirmed = max(confirmed, tracker.confirmed_total)
    assert confirmed == 0


def test_a_buoy_seen_off_its_place_by_a_misaligned_pose_is_still_the_buoy():
    buoy = (5.0, 0.0)
    ranges, angles = cast((0.0, 0.0), 0.0, [buoy], [C.BUOY_RADIUS_M])
    # the scan drawn from a pose 0.5 m and 3° off the true one: returns 0.5–0.8 m off the buoy
    dets = detect(ranges, angles, (0.0, 0.5, math.radians(3.0)), C.RADAR_RANGE_M, buoy_xy=[buoy])
    assert len(dets) == 1 and dets[0].buoy_index == 0


def test_a_still_ghost_beside_a_known_buoy_is_not_reported_as_a_vessel_but_a_moving_one_is():
    buoy = (5.0, 0.0)
    for velocity, reported in (((0.0, 0.0), False), ((0.0, 1.0), True)):
        tracker = Tracker(buoy_ids=["B1"], buoy_xy=[buoy])
        # an object 1.7 m off the buoy's centre: still (the buoy's returns displaced), or moving past
        history = fly_target(tracker, (5.0, -1.7), velocity, seconds=2.0)
        vessels = [tr for tr in history[-1][2] if tr.is_vessel]
        assert bool(vessels) is reported


def test_the_gate_distance_is_the_mahalanobis_distance_of_a_general_solver():
    from runtime.tracking import kalman as kf
    rng = np.random.default_rng(0)
    for _ in range(200):
        a = rng.normal(size=(4, 4))
        p = a @ a.T + 0.1 * np.eye(4)
        x, z = rng.normal(size=4), rng.normal(size=2)
        nu, s = kf.innovation(x, p, z, 0.35)
        assert kf.mahalanobis2(x, p, z, 0.35) == pytest.approx(float(nu @ np.linalg.solve(s, nu)), rel=1e-9)


def test_a_track_with_no_relative_motion_is_logged_as_standard_json():
    # a buoy track seen from a boat at rest: no relative motion, TCPA infinite; the log line is
    # standard JSON (a strict parser refuses Infinity) with tcpa_s null, as docs/interfaces.md says
    import io
    import json
    from types import SimpleNamespace

    from runtime.runner import MissionRunner
    from runtime.tracking import TargetTrack
    buoy = TargetTrack("B1", "confirmed", 0.0, 5.0, 0.0, 0.0, 5.0, math.pi / 2, 5.0, math.inf, 2.0, 0.0, 0.1, 0)
    out = io.StringIO()
    MissionRunner.log(SimpleNamespace(recorder=None, log_file=out), {"t": 1.0, "tracks": [buoy.as_dict()]})

    def refuse(constant):
        raise ValueError(f"non-standard JSON constant {constant}")
    (logged,) = json.loads(out.getvalue(), parse_constant=refuse)["tracks"]
    assert logged["tcpa_s"] is None and logged["cpa_m"] == 5.0 and logged["buoy_index"] == 0


# --------------------------------------------------------------------------- bad input: stops, turns, merges
def fly_paths(tracker, paths, seconds, period_s=0.1):
    """Targets at ``paths[i](t)`` (x, y), scans cast every period, the own ship still at the
    origin; returns [(t, [true positions], tracks)]."""
    out = []
    for k in range(int(round(seconds / period_s)) + 1):
        t = k * period_s
        centres = [np.asarray(p(t), float) for p in paths]
        ranges, angles = cast((0.0, 0.0), 0.0, centres, [C.OBSTACLE_RADIUS_M] * len(centres))
        tracker.update(t, detect(ranges, angles, (0.0, 0.0, 0.0), C.RADAR_RANGE_M), (0.0, 0.0), C.RADAR_RANGE_M)
        out.append((t, centres, [tr for tr in tracker.tracks(t, (0.0, 0.0, 0.0, 0.0)) if tr.is_vessel]))
    return out


def test_a_target_that_stops_keeps_its_track_and_reads_stationary():
    # north at 1 m/s from (6, -4) for 3 s, then at rest at (6, -1)
    stop = lambda t: (6.0, -4.0 + min(t, 3.0))                             # noqa: E731
    history = fly_paths(Tracker(), [stop], seconds=7.0)
    ids = {tr.track_id for _t, _c, tracks in history for tr in tracks if tr.confirmed}
    assert ids == {"T1"}                                                     # never lost, never doubled
    late = [tracks[0] for t, _c, tracks in history if t >= 6.0]
    assert all(tr.speed_mps < 0.2 for tr in late)                            # at rest by its track 3 s on
    assert all(math.dist((tr.x_m, tr.y_m), (6.0, -1.0)) < 0.3 for tr in late)


def test_a_target_that_turns_hard_keeps_its_track_and_its_new_course():
    # north at 1 m/s from (5, -4); at t = 3 s a 90° turn to the east (ENU course 0)
    def turn(t):
        return (5.0, -4.0 + t) if t <= 3.0 else (5.0 + (t - 3.0), -1.0)
    history = fly_paths(Tracker(), [turn], seconds=6.0)
    ids = {tr.track_id for _t, _c, tracks in history for tr in tracks if tr.confirmed}
    assert ids == {"T1"}
    # a constant-velocity filter lags a turn it does not model: on the new course 2.5 s later
    late = [tracks[0] for t, _c, tracks in history if t >= 5.5]
    assert all(abs(math.remainder(tr.course_rad, 2 * math.pi)) < math.radians(10.0) for tr in late)
    assert all(tr.speed_mps == pytest.approx(1.0, abs=0.1) for tr in late)


def test_targets_that_merge_and_split_leave_no_ghost_and_are_tracked_again():
    # two vessels cross: from (4, -4) and (10, -4), 0.75 m/s inwards and 1 m/s north; their
    # hulls overlap (one radar object) around t = 4 s at (7, 0), then separate
    a = lambda t: (4.0 + 0.75 * t, -4.0 + t)                                 # noqa: E731
    b = lambda t: (10.0 - 0.75 * t, -4.0 + t)                                # noqa: E731
    history = fly_paths(Tracker(), [a, b], seconds=9.0)
    for t, centres, tracks in history:
        for tr in tracks:
            if tr.confirmed:          # every confirmed track lies on one of the vessels: no ghost
                assert min(math.dist((tr.x_m, tr.y_m), c) for c in centres) < 1.5, (t, tr)
    # 1.5 s after the hulls are 3 m apart (t = 6 s), each vessel has a confirmed track on it again
    for t, centres, tracks in history:
        if t >= 7.5:
            for c in centres:
                assert any(tr.confirmed and math.dist((tr.x_m, tr.y_m), c) < 0.75 for tr in tracks), (t, c)
