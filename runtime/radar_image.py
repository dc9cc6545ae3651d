"""Radar image encoding of the paper's §3.3.3 (Figures 11–13, eq. 24), drawn with OpenCV.

Four steps, with the readings chosen where the paper is vague or garbled:

1. Polar → Cartesian: beam ``i`` (range ``d_i``, body angle ``θ_i`` CCW from the bow) lands at
   ``d_i·(cos(θ_i + ψ), sin(θ_i + ψ))``, world-aligned, own ship at the origin. The image
   frame is that plane rotated so that the direction ``frame_heading_rad`` points up: north-up
   for the default π/2; the §3.4 local frame passes θ_ref. Image-frame angle of beam ``i``:
   ``ψ + θ_i − frame_heading + π/2``.
2. Returns (beams with ``d_i < range_max``) are drawn as points and neighbouring returns
   (beams ``i``, ``i+1``) are joined by 1-px segments of value 255: the obstacle contours.
   Neighbours whose points lie more than :data:`CONTOUR_JOIN_MAX_M` apart are left unjoined:
   they belong to different objects (a boat in front of a buoy), and a segment between
   them would paint a wall that is not there.
   The last beam joins the first when the scan closes the circle (the angular gap from the
   last beam to the first is at most 1.5 times the first beam step), so a partial field of
   view gets no chord across its blind sector. Beams without a return draw nothing.
3. History, eq. 24 read as ``RIH_t = clip(RI_t + γ·RIH_{t−1}, 0, 255)``: the newest frame at
   full intensity, older ones decaying by exactly γ per frame (the printed ``clip(γ·RI_t +
   RIH_{t−1})`` would never fade). RI_t is binary (0 or 255), so this equals multiplying the
   history by γ and painting 255 over it, which is how it is computed; the history is
   float32, so there is no uint8 rounding drift.
4. Overlays on a rounded uint8 copy, never fed back into the history: the safety-radius disc
   (filled, radius ``R_usv``, value :data:`SAFETY_DISC_VALUE`) and the heading pointer (centre
   to disc edge along the own ship's heading in the image frame, value
   :data:`HEADING_POINTER_VALUE`).

Pixels: the image spans ``[-range_max, range_max]`` m on both axes, own ship at the centre
``cx = cy = (size_px − 1)/2`` (pixel centres at integer indices, so the image edges are the
pixel borders at ±range_max); scale ``size_px/(2·range_max)`` px/m; a point ``(x, y)`` m is
at column ``cx + x·scale``, row ``cy − y·scale`` (y up). Drawing uses 1/16-px sub-pixel
coordinates (cv2 ``shift``).
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from runtime.constants import RADAR_DECAY, RADAR_IMAGE_SIZE_PX, RADAR_RANGE_M, SAFETY_RADIUS_M

CONTOUR_VALUE = 255
"""Grey value of radar returns and contours in RI_t."""
SAFETY_DISC_VALUE = 128
"""Grey value of the safety-radius disc overlay."""
HEADING_POINTER_VALUE = 255
"""Grey value of the heading pointer drawn over the disc."""

CONTOUR_JOIN_MAX_M = 1.0
"""Neighbouring returns further apart than this are not joined (at 2° beam spacing and
10 m range neighbours on one object are 0.35 m apart)."""

_SHIFT = 4
_ONE = 1 << _SHIFT  # sub-pixel units per pixel


def sanitize_ranges(ranges, range_max_m: float, range_min_m: float = 0.0) -> np.ndarray:
    """Float copy of ``ranges`` with inf, NaN, values below ``range_min_m`` or above
    ``range_max_m`` replaced by ``range_max_m`` (no return, docs/interfaces.md, Conventions)."""
    r = np.asarray(ranges, dtype=float)
    valid = (r >= range_min_m) & (r <= range_max_m)  # False for NaN
    return np.where(valid, r, float(range_max_m))


def scan_to_points(ranges, beam_angles_rad, heading_rad: float, frame_heading_rad: float = math.pi / 2):
    """Beam endpoints (B, 2) in metres in the image frame (x right, y up), step 1 of §3.3.3."""
    angle = np.asarray(beam_angles_rad, dtype=float) + (heading_rad - frame_heading_rad + math.pi / 2)
    r = np.asarray(ranges, dtype=float)
    return np.stack([r * np.cos(angle), r * np.sin(angle)], axis=-1)


def _scan_closes(beam_angles_rad: np.ndarray) -> bool:
    """Whether the last beam neighbours the first: their angular gap is at most 1.5 beam steps."""
    if beam_angles_rad.shape[0] < 2:
        return False
    step = abs(math.remainder(beam_angles_rad[1] - beam_angles_rad[0], 2.0 * math.pi))
    gap = abs(math.remainder(beam_angles_rad[0] - beam_angles_rad[-1], 2.0 * math.pi))
    return gap <= 1.5 * step


def draw_scan(image: np.ndarray, ranges, beam_angles_rad, heading_rad: float, frame_heading_rad: float,
              range_max_m: float, join_max_m: float = CONTOUR_JOIN_MAX_M) -> None:
    """Draw one frame RI_t (returns and contours, :data:`CONTOUR_VALUE`) into ``image`` in place."""
    angles = np.asarray(beam_angles_rad, dtype=float)
    r = sanitize_ranges(ranges, range_max_m)
    hit = r < range_max_m
    if not hit.any():
        return
    size = image.shape[0]
    scale = size / (2.0 * range_max_m)
    centre = (size - 1) / 2.0
    xy = scan_to_points(r, angles, heading_rad, frame_heading_rad)
    pix = np.rint(np.stack([centre + xy[:, 0] * scale, centre - xy[:, 1] * scale], axis=-1) * _ONE).astype(np.int32)
    nxt = np.arange(1, r.shape[0] + 1)
    nxt[-1] = 0 if _scan_closes(angles) else r.shape[0] - 1
    joined = hit & hit[nxt] & (np.linalg.norm(xy[nxt] - xy, axis=-1) <= join_max_m)
    end = np.where(joined[:, None], pix[nxt], pix)  # an isolated return: a 1-point segment
    segments = np.stack([pix[hit], end[hit]], axis=1)
    cv2.polylines(image, segments, False, CONTOUR_VALUE, 1, cv2.LINE_8, _SHIFT)


def render(history: np.ndarray, heading_image_rad: float, safety_radius_m: float, range_max_m: float) -> np.ndarray:
    """uint8 image of a float history with the safety disc and heading pointer overlaid (step 4)."""
    out = cv2.convertScaleAbs(history)  # rounds and saturates; the history is ≥ 0
    size = history.shape[0]
    radius = safety_radius_m * size / (2.0 * range_max_m)
    centre = (size - 1) / 2.0
    c = (round(centre * _ONE), round(centre * _ONE))
    cv2.circle(out, c, round(radius * _ONE), SAFETY_DISC_VALUE, -1, cv2.LINE_8, _SHIFT)
    tip = (round((centre + radius * math.cos(heading_image_rad)) * _ONE),
           round((centre - radius * math.sin(heading_image_rad)) * _ONE))
    cv2.line(out, c, tip, HEADING_POINTER_VALUE, 1, cv2.LINE_8, _SHIFT)
    return out


class RadarImageEncoder:
    """Stateful §3.3.3 encoder of one radar stream: scans in, uint8 (size_px, size_px) images out."""

    def __init__(self, size_px: int = RADAR_IMAGE_SIZE_PX, range_max_m: float = RADAR_RANGE_M,
                 decay: float = RADAR_DECAY, safety_radius_m: float = SAFETY_RADIUS_M,
                 join_max_m: float = CONTOUR_JOIN_MAX_M):
        self.size_px = int(size_px)
        self.join_max_m = float(join_max_m)
        self.range_max_m = float(range_max_m)
        self.decay = float(decay)
        self.safety_radius_m = float(safety_radius_m)
        self.scale_px_per_m = self.size_px / (2.0 * self.range_max_m)
        self.centre_px = (self.size_px - 1) / 2.0
        self.history = np.zeros((self.size_px, self.size_px), np.float32)

    def reset(self) -> None:
        """Forget the history (a new episode or a new avoidance manoeuvre)."""
        self.history.fill(0.0)

    def encode(self, ranges, beam_angles_rad, heading_rad: float, frame_heading_rad: float = math.pi / 2) -> np.ndarray:
        """Fuse one scan into the history and return the overlaid image (any beam count)."""
        self.history *= self.decay
        draw_scan(self.history, ranges, beam_angles_rad, heading_rad, frame_heading_rad, self.range_max_m,
                  self.join_max_m)
        return render(self.history, heading_rad - frame_heading_rad + math.pi / 2,
                      self.safety_radius_m, self.range_max_m)


class BatchRadarImageEncoder:
    """:class:`RadarImageEncoder` for ``n_envs`` parallel training environments."""

    def __init__(self, n_envs: int, size_px: int = RADAR_IMAGE_SIZE_PX, range_max_m: float = RADAR_RANGE_M,
                 decay: float = RADAR_DECAY, safety_radius_m: float = SAFETY_RADIUS_M,
                 join_max_m: float = CONTOUR_JOIN_MAX_M):
        self.n_envs = int(n_envs)
        self.join_max_m = float(join_max_m)
        self.size_px = int(size_px)
        self.range_max_m = float(range_max_m)
        self.decay = float(decay)
        self.safety_radius_m = float(safety_radius_m)
        self.history = np.zeros((self.n_envs, self.size_px, self.size_px), np.float32)

    def reset(self, mask=None) -> None:
        """Forget the history of the environments selected by a bool mask (n_envs,); all if None."""
        if mask is None:
            self.history.fill(0.0)
        else:
            self.history[np.asarray(mask, bool)] = 0.0

    def encode(self, ranges, beam_angles_rad, heading_rad, frame_heading_rad=math.pi / 2, index=None) -> np.ndarray:
        """Scans (K, B), shared beam angles (B,), headings (K,), frame headings (K,) or scalar
        → uint8 images (K, size_px, size_px), for the environments ``index`` (all if None, K = n_envs)."""
        index = np.arange(self.n_envs) if index is None else np.asarray(index, dtype=int).reshape(-1)
        k_envs = index.shape[0]
        ranges = np.asarray(ranges, dtype=float)
        heading = np.broadcast_to(np.asarray(heading_rad, dtype=float), (k_envs,))
        frame = np.broadcast_to(np.asarray(frame_heading_rad, dtype=float), (k_envs,))
        out = np.empty((k_envs, self.size_px, self.size_px), np.uint8)
        for j, k in enumerate(index):
            history = self.history[k]
            history *= self.decay
            draw_scan(history, ranges[j], beam_angles_rad, heading[j], frame[j], self.range_max_m, self.join_max_m)
            out[j] = render(history, heading[j] - frame[j] + math.pi / 2, self.safety_radius_m, self.range_max_m)
        return out
