"""Radar image encoding (runtime/radar_image.py, paper §3.3.3): pixels computed by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest

from runtime.radar_image import (
    HEADING_POINTER_VALUE,
    SAFETY_DISC_VALUE,
    BatchRadarImageEncoder,
    RadarImageEncoder,
    sanitize_ranges,
    scan_to_points,
)

RMAX = 10.0
GAMMA = 0.8
NORTH, EAST = math.pi / 2, 0.0


def angles(n):
    return np.arange(n) * (2 * math.pi / n)


def obstacle_scan(bearing_rad, n_beams=360, d=5.0, radius=0.75):
    """Hand-computed ranges of a circle at distance d and body bearing ``bearing_rad``:
    d·cos δ − sqrt(R² − d² sin² δ) where the beam meets it, range_max elsewhere."""
    delta = np.remainder(angles(n_beams) - bearing_rad + math.pi, 2 * math.pi) - math.pi
    disc = radius**2 - (d * np.sin(delta)) ** 2
    hit = (disc >= 0) & (np.cos(delta) > 0)
    return np.where(hit, d * np.cos(delta) - np.sqrt(np.where(hit, disc, 0.0)), RMAX)


def pixel(enc, x_m, y_m):
    """(row, col) of the pixel nearest to image-frame point (x, y) metres."""
    return round(enc.centre_px - y_m * enc.scale_px_per_m), round(enc.centre_px + x_m * enc.scale_px_per_m)


def near(img, rc, half=1):
    r, c = rc
    return img[max(r - half, 0):r + half + 1, max(c - half, 0):c + half + 1].max()


def pixel_radius(enc):
    """Distance (px) of every pixel centre from the image centre."""
    idx = np.arange(enc.size_px) - enc.centre_px
    return np.hypot(idx[:, None], idx[None, :])


def test_geometry_of_the_encoder():
    enc = RadarImageEncoder(256, RMAX, GAMMA, 1.0)
    assert enc.scale_px_per_m == pytest.approx(12.8)
    assert enc.centre_px == pytest.approx(127.5)


@pytest.mark.parametrize("size", [256, 64])
def test_safety_disc_and_nothing_else_for_an_empty_scan(size):
    enc = RadarImageEncoder(size, RMAX, GAMMA, 1.0)
    img = enc.encode(np.full(360, RMAX), angles(360), NORTH)
    assert img.dtype == np.uint8 and img.shape == (size, size)
    rad = pixel_radius(enc)
    r_disc = 1.0 * enc.scale_px_per_m
    assert set(np.unique(img[rad <= 0.9 * r_disc])) <= {SAFETY_DISC_VALUE, HEADING_POINTER_VALUE}
    assert np.all(img[rad >= 1.2 * r_disc] == 0)
    # The disc is the disc value away from the pointer (heading north: pointer goes up).
    assert img[pixel(enc, 0.0, -0.5)] == SAFETY_DISC_VALUE
    assert img[pixel(enc, -0.5, 0.0)] == SAFETY_DISC_VALUE


def test_heading_pointer_direction():
    enc = RadarImageEncoder(256, RMAX, GAMMA, 1.0)
    empty = np.full(360, RMAX)
    img = enc.encode(empty, angles(360), NORTH)
    up, right = pixel(enc, 0.0, 0.6), pixel(enc, 0.6, 0.0)
    assert near(img, up) == HEADING_POINTER_VALUE
    assert near(img, right) == SAFETY_DISC_VALUE
    img = enc.encode(empty, angles(360), EAST)            # north-up frame: pointer to the right
    assert near(img, right) == HEADING_POINTER_VALUE
    assert near(img, up) == SAFETY_DISC_VALUE
    img = enc.encode(empty, angles(360), EAST, frame_heading_rad=EAST)  # local frame, up = east
    assert near(img, up) == HEADING_POINTER_VALUE


def lit_outside_disc(enc, img):
    return (img > 0) & (pixel_radius(enc) > 1.2 * enc.scale_px_per_m)


def assert_obstacle_at(enc, img, x_m, y_m, radius=0.75):
    """The near surface of the obstacle centred at (x, y) is lit, and nothing else is."""
    d = math.hypot(x_m, y_m)
    near_side = ((d - radius) * x_m / d, (d - radius) * y_m / d)
    assert near(img, pixel(enc, *near_side)) == 255
    rows, cols = np.nonzero(lit_outside_disc(enc, img))
    x = (cols - enc.centre_px) / enc.scale_px_per_m
    y = (enc.centre_px - rows) / enc.scale_px_per_m
    assert rows.size > 0
    assert np.all(np.hypot(x - x_m, y - y_m) <= radius + 1.5 / enc.scale_px_per_m)


def test_obstacle_due_north_heading_north():
    enc = RadarImageEncoder(256, RMAX, GAMMA, 1.0)
    img = enc.encode(obstacle_scan(0.0), angles(360), NORTH)
    assert_obstacle_at(enc, img, 0.0, 5.0)
    assert near(img, pixel(enc, 0.0, 4.25)) == 255       # row cy − 4.25·scale ≈ 73, col cx


def test_obstacle_due_north_heading_east_is_still_north_in_a_north_up_image():
    enc = RadarImageEncoder(256, RMAX, GAMMA, 1.0)
    img = enc.encode(obstacle_scan(math.pi / 2), angles(360), EAST)    # 90° to port
    assert_obstacle_at(enc, img, 0.0, 5.0)


def test_local_frame_with_east_up_shows_a_northern_obstacle_on_the_left():
    enc = RadarImageEncoder(256, RMAX, GAMMA, 1.0)
    img = enc.encode(obstacle_scan(math.pi / 2), angles(360), EAST, frame_heading_rad=EAST)
    assert_obstacle_at(enc, img, -5.0, 0.0)
    assert near(img, pixel(enc, -4.25, 0.0)) == 255


def test_neighbouring_returns_are_joined_and_isolated_ones_are_points():
    enc = RadarImageEncoder(256, RMAX, GAMMA, 1.0, join_max_m=math.inf)
    ranges = np.full(7, RMAX)
    ranges[[0, 1, 4]] = 5.0
    img = enc.encode(ranges, angles(7), NORTH)
    a1 = 2 * math.pi / 7 + math.pi / 2                 # beam 1's image angle (beam 0 is up)
    p0, p1 = np.array([0.0, 5.0]), 5.0 * np.array([math.cos(a1), math.sin(a1)])
    assert near(img, pixel(enc, *((p0 + p1) / 2))) == 255          # the chord between 0 and 1
    a4 = 4 * 2 * math.pi / 7 + math.pi / 2
    p4 = 5.0 * np.array([math.cos(a4), math.sin(a4)])
    assert near(img, pixel(enc, *p4)) == 255                       # isolated return: a point
    # Nothing else: every lit pixel lies on the chord p0–p1 or at p4 (no joins across misses).
    rows, cols = np.nonzero(lit_outside_disc(enc, img))
    q = np.stack([cols - enc.centre_px, enc.centre_px - rows], axis=1) / enc.scale_px_per_m
    u = np.clip((q - p0) @ (p1 - p0) / np.dot(p1 - p0, p1 - p0), 0.0, 1.0)
    to_chord = np.linalg.norm(q - (p0 + u[:, None] * (p1 - p0)), axis=1)
    to_p4 = np.linalg.norm(q - p4, axis=1)
    assert np.all(np.minimum(to_chord, to_p4) <= 1.0 / enc.scale_px_per_m)


def test_full_circle_closes_and_a_partial_field_of_view_does_not():
    enc = RadarImageEncoder(256, RMAX, GAMMA, 1.0, join_max_m=math.inf)
    full = enc.encode(np.full(8, 5.0), angles(8), NORTH)
    # Last beam (315° → image angle 45°) and beam 0 (image angle 90°): the chord's midpoint.
    mid = 5.0 * (np.array([math.cos(math.radians(45)), math.sin(math.radians(45))]) + [0.0, 1.0]) / 2
    assert near(full, pixel(enc, *mid)) == 255
    enc.reset()
    fov = np.arange(6) * (math.pi / 4)                  # 0°..225°: a 90° blind sector
    part = enc.encode(np.full(6, 5.0), fov, NORTH)
    mid = 5.0 * (np.array([math.cos(math.radians(-45)), math.sin(math.radians(-45))]) + [0.0, 1.0]) / 2
    assert near(part, pixel(enc, *mid), 3) == 0


def test_returns_far_apart_are_not_joined():
    # beams 0 and 1 (1° apart) hit things at 3 m and 8 m: different objects, no segment
    enc = RadarImageEncoder(256, RMAX, GAMMA, 1.0)
    ranges = np.full(360, RMAX)
    ranges[0], ranges[1] = 3.0, 8.0
    img = enc.encode(ranges, angles(360), NORTH)
    a1 = math.radians(1) + math.pi / 2
    p0, p1 = np.array([0.0, 3.0]), 8.0 * np.array([math.cos(a1), math.sin(a1)])
    assert near(img, pixel(enc, *p0)) == 255 and near(img, pixel(enc, *p1)) == 255
    assert near(img, pixel(enc, *((p0 + p1) / 2)), 2) == 0
    # the same two returns 0.5 m apart are one object: joined
    enc.reset()
    ranges[1] = 3.0 + 0.5
    img = enc.encode(ranges, angles(360), NORTH)
    p1 = 3.5 * np.array([math.cos(a1), math.sin(a1)])
    assert near(img, pixel(enc, *((p0 + p1) / 2))) == 255


def test_history_decays_by_exactly_gamma_per_frame():
    enc = RadarImageEncoder(256, RMAX, GAMMA, 1.0)
    first = enc.encode(obstacle_scan(0.0), angles(360), NORTH)
    lit = lit_outside_disc(enc, first)
    assert np.all(first[lit] == 255)
    empty = np.full(360, RMAX)
    for k in range(1, 9):
        img = enc.encode(empty, angles(360), NORTH)
        assert np.all(img[lit] == round(255 * GAMMA**k)), k
        assert np.all(img[~lit & lit_outside_disc(enc, img)] == 0)


def test_overlapping_frames_clip_at_255():
    enc = RadarImageEncoder(256, RMAX, GAMMA, 1.0)
    scan = obstacle_scan(0.0)
    for _ in range(5):
        img = enc.encode(scan, angles(360), NORTH)
    lit = lit_outside_disc(enc, img)
    assert np.all(img[lit] == 255)
    assert enc.history.max() == 255.0


def test_reset_forgets_the_history():
    enc = RadarImageEncoder(128, RMAX, GAMMA, 1.0)
    enc.encode(obstacle_scan(0.0), angles(360), NORTH)
    enc.reset()
    img = enc.encode(np.full(360, RMAX), angles(360), NORTH)
    assert not lit_outside_disc(enc, img).any()


def test_beam_count_may_change_between_calls():
    enc = RadarImageEncoder(256, RMAX, GAMMA, 1.0)
    first = enc.encode(obstacle_scan(0.0, 360), angles(360), NORTH)
    lit_north = lit_outside_disc(enc, first)
    img = enc.encode(obstacle_scan(math.pi, 1000), angles(1000), NORTH)    # now due south
    assert_obstacle_at(enc, np.where(lit_north, 0, img), 0.0, -5.0)
    assert np.all(img[lit_north] == round(255 * GAMMA))
    img = enc.encode(obstacle_scan(-math.pi / 2, 7, d=5.0, radius=3.0), angles(7), NORTH)
    assert img.shape == (256, 256)


def test_sanitize_ranges():
    out = sanitize_ranges([np.inf, np.nan, -1.0, 11.0, 5.0, 10.0, 0.0, -np.inf], 10.0)
    assert out.dtype == float
    assert out.tolist() == [10.0, 10.0, 10.0, 10.0, 5.0, 10.0, 0.0, 10.0]
    assert sanitize_ranges([0.1, 0.3], 10.0, range_min_m=0.2).tolist() == [10.0, 0.3]


def test_encoder_treats_invalid_ranges_as_no_return():
    enc = RadarImageEncoder(128, RMAX, GAMMA, 1.0)
    img = enc.encode([np.inf, np.nan, -1.0, 12.0], angles(4), NORTH)
    assert not lit_outside_disc(enc, img).any()


def test_scan_to_points():
    pts = scan_to_points([2.0, 3.0], [0.0, math.pi / 2], EAST)      # north-up, heading east
    np.testing.assert_allclose(pts, [[2.0, 0.0], [0.0, 3.0]], atol=1e-12)
    pts = scan_to_points([2.0], [0.0], NORTH, frame_heading_rad=EAST)  # heading north, east up
    np.testing.assert_allclose(pts, [[-2.0, 0.0]], atol=1e-12)


def test_batch_encoder_equals_single_encoders():
    n, size = 3, 96
    rng = np.random.default_rng(0)
    batch = BatchRadarImageEncoder(n, size, RMAX, GAMMA, 1.0)
    singles = [RadarImageEncoder(size, RMAX, GAMMA, 1.0) for _ in range(n)]
    frame = np.array([NORTH, 0.3, -2.0])
    for t in range(4):
        if t == 2:
            mask = np.array([False, True, False])
            batch.reset(mask)
            singles[1].reset()
        heading = rng.uniform(-math.pi, math.pi, n)
        ranges = np.stack([obstacle_scan(b, 180, d=rng.uniform(2, 9)) for b in rng.uniform(-3, 3, n)])
        out = batch.encode(ranges, angles(180), heading, frame)
        assert out.shape == (n, size, size) and out.dtype == np.uint8
        for k in range(n):
            np.testing.assert_array_equal(out[k], singles[k].encode(ranges[k], angles(180), heading[k], frame[k]))
    batch.reset()
    assert not batch.history.any()
