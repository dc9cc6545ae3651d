"""Ray-casting radar (sitl/radar.py, paper §3.3.1): hand-computed geometry, the loop
reference, and properties."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from sitl.radar import beam_angles, cast_radar, cast_radar_loop

RMAX = 10.0
ORIGIN = np.zeros((1, 2))
BOTH = pytest.mark.parametrize("cast", [cast_radar, cast_radar_loop], ids=["vectorised", "loop"])


def scan(cast, centers, radii, heading=0.0, position=ORIGIN, **kw):
    return cast(position, np.atleast_1d(heading), np.asarray(centers, float), radii, range_max_m=RMAX, **kw)[0]


def test_beam_angles():
    assert np.allclose(beam_angles(4), [0, math.pi / 2, math.pi, 3 * math.pi / 2])
    assert beam_angles(1).tolist() == [0.0]
    with pytest.raises(ValueError):
        beam_angles(0)


@BOTH
def test_beam_through_centre_reads_d_minus_r(cast):
    r = scan(cast, [[5.0, 0.0]], [1.0])
    assert r[0] == pytest.approx(4.0)
    assert r[180] == RMAX


@BOTH
def test_tangent_beam_grazes_at_sqrt_d2_minus_r2(cast):
    # Centre (4, 1), R = 1: the bow beam (along +x) touches the circle at (4, 0).
    assert scan(cast, [[4.0, 1.0]], [1.0])[0] == pytest.approx(math.sqrt(17.0 - 1.0))
    # Moved 1 mm further off the beam: a miss.
    assert scan(cast, [[4.0, 1.001]], [1.0])[0] == RMAX


@BOTH
def test_object_behind_the_ray_is_not_seen(cast):
    r = scan(cast, [[-5.0, 0.0]], [1.0])
    assert r[0] == RMAX
    assert r[180] == pytest.approx(4.0)


@BOTH
def test_object_beyond_range_reads_range_max(cast):
    assert scan(cast, [[12.0, 0.0]], [1.0])[0] == RMAX          # surface at 11 m
    assert scan(cast, [[10.5, 0.0]], [1.0])[0] == pytest.approx(9.5)


@BOTH
def test_overlapping_objects_give_the_nearest_surface(cast):
    # Surfaces on the bow beam at 5 − 1 = 4 m and 5.5 − 2 = 3.5 m, in either order.
    assert scan(cast, [[5.0, 0.0], [5.5, 0.0]], [1.0, 2.0])[0] == pytest.approx(3.5)
    assert scan(cast, [[5.5, 0.0], [5.0, 0.0]], [2.0, 1.0])[0] == pytest.approx(3.5)


@BOTH
def test_heading_rotates_the_scan_counter_clockwise(cast):
    north = [[0.0, 5.0]]
    r = scan(cast, north, [1.0], heading=math.pi / 2)    # heading north: dead ahead
    assert r[0] == pytest.approx(4.0)
    r = scan(cast, north, [1.0], heading=0.0)            # heading east: 90° to port
    assert r[90] == pytest.approx(4.0)
    assert r[270] == RMAX


@BOTH
def test_position_is_the_ray_origin(cast):
    r = scan(cast, [[13.0, -2.0]], [1.0], position=np.array([[10.0, -2.0]]))
    assert r[0] == pytest.approx(2.0)


@BOTH
def test_seven_beams(cast):
    a = 3 * 2 * math.pi / 7
    r = scan(cast, [[5 * math.cos(a), 5 * math.sin(a)]], [1.0], n_beams=7)
    assert r.shape == (7,)
    assert r[3] == pytest.approx(4.0)
    # Half-width asin(1/5) = 11.5° < the 51° beam spacing: no other beam hits.
    assert np.all(np.delete(r, 3) == RMAX)


@BOTH
def test_thousand_beams_hit_count(cast):
    r = scan(cast, [[0.0, 5.0]], [1.0], n_beams=1000)
    assert r[250] == pytest.approx(4.0)                  # beam 250 is at 90°
    # Beams within asin(R/d) of the bearing hit: 32 either side of beam 250.
    half = math.floor(math.asin(0.2) / (2 * math.pi / 1000))
    assert half == 32
    assert np.flatnonzero(r < RMAX).tolist() == list(range(250 - half, 250 + half + 1))


@BOTH
def test_single_beam(cast):
    assert scan(cast, [[5.0, 0.0]], [1.0], n_beams=1).tolist() == pytest.approx([4.0])
    assert scan(cast, [[0.0, 5.0]], [1.0], n_beams=1).tolist() == [RMAX]


@BOTH
def test_no_objects(cast):
    r = cast(np.zeros((3, 2)), np.zeros(3), np.zeros((0, 2)), np.zeros(0), n_beams=12, range_max_m=RMAX)
    assert r.shape == (3, 12)
    assert np.all(r == RMAX)


@BOTH
def test_inside_a_circle_reads_zero_on_every_beam(cast):
    assert np.all(scan(cast, [[0.5, 0.0]], [1.0]) == 0.0)
    assert np.all(scan(cast, [[1.0, 0.0]], [1.0]) == 0.0)   # on the circle counts as inside


@BOTH
def test_padded_objects_are_masked_by_active(cast):
    centers = np.array([[[5.0, 0.0], [0.5, 0.0]], [[5.0, 0.0], [0.5, 0.0]]])  # 2nd would be "inside"
    active = np.array([[True, False], [False, False]])
    r = cast(np.zeros((2, 2)), np.zeros(2), centers, 1.0, range_max_m=RMAX, active=active)
    assert r[0, 0] == pytest.approx(4.0)
    assert np.all(r[1] == RMAX)


@BOTH
def test_shared_objects_broadcast_to_all_vessels(cast):
    positions = np.array([[0.0, 0.0], [2.0, 0.0]])
    r = cast(positions, np.array([0.0, math.pi]), np.array([[5.0, 0.0]]), 1.0, range_max_m=RMAX)
    assert r[0, 0] == pytest.approx(4.0)
    assert r[1, 180] == pytest.approx(2.0)                # heading west, object astern
    assert r[1, 0] == RMAX


def test_vectorised_matches_loop_on_random_scenes():
    rng = np.random.default_rng(1)
    n, m = 40, 6
    position = rng.uniform(-5, 5, (n, 2))
    heading = rng.uniform(-math.pi, math.pi, n)
    centers = rng.uniform(-12, 12, (n, m, 2))
    radii = rng.uniform(0.3, 2.0, (n, m))
    active = rng.random((n, m)) < 0.8
    for n_beams in (90, 360):
        fast = cast_radar(position, heading, centers, radii, n_beams=n_beams, range_max_m=RMAX, active=active)
        slow = cast_radar_loop(position, heading, centers, radii, n_beams=n_beams, range_max_m=RMAX, active=active)
        assert (fast < RMAX).mean() > 0.05                  # the scenes do contain returns
        np.testing.assert_allclose(fast, slow, atol=1e-9)


# ---------------------------------------------------------------- properties
coord = st.floats(-12.0, 12.0, allow_nan=False)
scene = st.tuples(
    st.tuples(coord, coord),                                            # vessel position
    st.floats(-math.pi, math.pi),                                       # heading
    st.lists(st.tuples(coord, coord, st.floats(0.1, 3.0)), min_size=0, max_size=5),
    st.integers(1, 400),                                                # beam count
)


def _arrays(position, heading, objects):
    centers = np.array([o[:2] for o in objects], float).reshape(-1, 2)
    radii = np.array([o[2] for o in objects], float)
    return np.array([position]), np.array([heading]), centers, radii


def _well_conditioned(position, heading, objects, n_beams):
    """No object on the vessel's boundary and no beam within 1e-7 rad of a tangent, where a
    rounding difference rightly flips hit and miss."""
    for x, y, r in objects:
        dx, dy = x - position[0], y - position[1]
        d = math.hypot(dx, dy)
        if abs(d - r) < 1e-6:
            return False
        if d > r:
            bearing = math.atan2(dy, dx) - heading
            half = math.asin(r / d)
            off = np.abs(np.remainder(beam_angles(n_beams) - bearing + math.pi, 2 * math.pi) - math.pi)
            if np.any(np.abs(off - half) < 1e-7):
                return False
    return True


@settings(max_examples=200, deadline=None)
@given(scene)
def test_ranges_within_bounds(s):
    position, heading, objects, n_beams = s
    r = cast_radar(*_arrays(position, heading, objects), n_beams=n_beams, range_max_m=RMAX)
    assert r.shape == (1, n_beams)
    assert np.all((r >= 0.0) & (r <= RMAX))


def _rotate_about(position, objects, angle):
    c, s = math.cos(angle), math.sin(angle)
    out = []
    for x, y, r in objects:
        dx, dy = x - position[0], y - position[1]
        out.append((position[0] + c * dx - s * dy, position[1] + s * dx + c * dy, r))
    return out


@settings(max_examples=200, deadline=None)
@given(scene)
def test_rotating_objects_by_one_beam_step_shifts_the_scan_by_one_beam(s):
    position, heading, objects, n_beams = s
    step = 2 * math.pi / n_beams
    rotated = _rotate_about(position, objects, step)
    assume(_well_conditioned(position, heading, objects, n_beams))
    assume(_well_conditioned(position, heading, rotated, n_beams))
    before = cast_radar(*_arrays(position, heading, objects), n_beams=n_beams, range_max_m=RMAX)[0]
    after = cast_radar(*_arrays(position, heading, rotated), n_beams=n_beams, range_max_m=RMAX)[0]
    np.testing.assert_allclose(after, np.roll(before, 1), atol=1e-9)   # beam i now sees old beam i−1


@settings(max_examples=200, deadline=None)
@given(scene)
def test_rotating_the_whole_scene_leaves_the_body_frame_scan_unchanged(s):
    position, heading, objects, n_beams = s
    step = 2 * math.pi / n_beams
    rotated = _rotate_about(position, objects, step)
    assume(_well_conditioned(position, heading, objects, n_beams))
    assume(_well_conditioned(position, heading + step, rotated, n_beams))
    before = cast_radar(*_arrays(position, heading, objects), n_beams=n_beams, range_max_m=RMAX)[0]
    after = cast_radar(*_arrays(position, heading + step, rotated), n_beams=n_beams, range_max_m=RMAX)[0]
    np.testing.assert_allclose(after, before, atol=1e-9)
