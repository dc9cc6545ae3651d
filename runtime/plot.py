"""North-up mission charts drawn with OpenCV (a runtime dependency; no matplotlib needed).

:func:`mission_chart` draws the paper's Figure 21: the own ship's track coloured by
the module that steered each stretch (circle blue, goal-directed yellow, avoidance
red), obstacle tracks, buoys with their orbits, home, a 10 m grid and a legend.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from runtime import constants as C

# BGR
MODULE_COLOURS = {"circle": (200, 110, 20), "goal": (0, 190, 240), "avoid": (40, 40, 220), "blind": (150, 150, 150)}
OBSTACLE_COLOUR = (60, 60, 60)
BUOY_COLOUR = (0, 150, 0)
GRID_COLOUR = (232, 232, 232)


class Chart:
    """World (ENU metres) → pixel mapping for a square canvas around some points."""

    def __init__(self, points_xy: np.ndarray, size_px: int = 800, margin_px: int = 50, pad_m: float = 8.0,
                 header_px: int = 0):
        pts = np.asarray(points_xy, dtype=float).reshape(-1, 2)
        lo, hi = pts.min(0) - pad_m, pts.max(0) + pad_m
        span = float((hi - lo).max())
        centre = (lo + hi) / 2
        self.lo = centre - span / 2
        self.size, self.margin, self.header = size_px, margin_px, header_px
        self.scale = (size_px - 2 * margin_px) / span
        self.image = np.full((size_px + header_px, size_px, 3), 255, np.uint8)

    def px(self, xy) -> tuple[int, int]:
        x, y = float(xy[0]), float(xy[1])
        return (int(round(self.margin + (x - self.lo[0]) * self.scale)),
                int(round(self.header + self.size - self.margin - (y - self.lo[1]) * self.scale)))

    def grid(self, step_m: float = 10.0) -> None:
        hi = self.lo + (self.size - 2 * self.margin) / self.scale
        for g in np.arange(np.ceil(self.lo[0] / step_m) * step_m, hi[0] + 1e-9, step_m):
            cv2.line(self.image, self.px((g, self.lo[1])), self.px((g, hi[1])), GRID_COLOUR, 1)
        for g in np.arange(np.ceil(self.lo[1] / step_m) * step_m, hi[1] + 1e-9, step_m):
            cv2.line(self.image, self.px((self.lo[0], g)), self.px((hi[0], g)), GRID_COLOUR, 1)

    def polyline(self, xy, colour, thickness=2) -> None:
        pts = np.array([self.px(p) for p in np.asarray(xy).reshape(-1, 2)], np.int32)
        if len(pts) >= 2:
            cv2.polylines(self.image, [pts], False, colour, thickness, cv2.LINE_AA)

    def circle(self, xy, radius_m, colour, thickness=1) -> None:
        cv2.circle(self.image, self.px(xy), max(2, int(round(radius_m * self.scale))), colour, thickness, cv2.LINE_AA)

    def text(self, text, org, colour=(0, 0, 0), scale=0.5) -> None:
        cv2.putText(self.image, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, colour, 1, cv2.LINE_AA)

    def legend(self, entries, top_left=(12, 22)) -> None:
        x, y = top_left
        for label, colour in entries:
            cv2.line(self.image, (x, y - 4), (x + 22, y - 4), colour, 3, cv2.LINE_AA)
            self.text(label, (x + 30, y), (40, 40, 40))
            y += 20

    def save(self, path: Path) -> None:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        if not cv2.imwrite(str(path), self.image):
            raise OSError(f"could not write {path}")


def mission_chart(track, buoys, home_xy, obstacles=(), title: str = "", lines=()) -> Chart:
    """Figure 21: ``track`` rows (x, y, module); ``buoys`` rows (id, x, y, orbit_radius);
    ``obstacles`` a list of (N, 2) tracks; ``lines`` extra text under the title; ``home_xy``
    None: no home marker (a chart zoomed on part of a mission)."""
    xy = np.array([(t[0], t[1]) for t in track], float).reshape(-1, 2)
    pts = [xy] + ([] if home_xy is None else [np.array(home_xy, float).reshape(1, 2)])
    pts += [np.array([[b[1] - b[3], b[2] - b[3]], [b[1] + b[3], b[2] + b[3]]]) for b in buoys]
    pts += [np.asarray(o, float).reshape(-1, 2) for o in obstacles if len(o)]
    header = 26 + 18 * len(lines)
    ch = Chart(np.vstack(pts), header_px=header)
    ch.grid()
    for o in obstacles:
        ch.polyline(o, OBSTACLE_COLOUR, 1)
        if len(o):
            ch.circle(o[-1], C.OBSTACLE_RADIUS_M, OBSTACLE_COLOUR, -1)
    for bid, bx, by, radius in buoys:
        ch.circle((bx, by), radius, BUOY_COLOUR, 1)
        ch.circle((bx, by), C.BUOY_RADIUS_M, BUOY_COLOUR, -1)
        ch.text(str(bid), (ch.px((bx, by))[0] + 8, ch.px((bx, by))[1] - 8), BUOY_COLOUR)
    # track in runs of one module
    start = 0
    for i in range(1, len(track) + 1):
        if i == len(track) or track[i][2] != track[start][2]:
            seg = xy[max(start - 1, 0):i]
            ch.polyline(seg, MODULE_COLOURS.get(track[start][2], (0, 0, 0)), 2)
            start = i
    if home_xy is not None:
        hp = ch.px(home_xy)
        cv2.drawMarker(ch.image, hp, (0, 0, 0), cv2.MARKER_TRIANGLE_UP, 14, 2)
        ch.text("home", (hp[0] + 10, hp[1] + 16))
    ch.text(title, (12, 18), (0, 0, 0), 0.55)
    for k, line in enumerate(lines):
        ch.text(line, (12, 38 + 18 * k), (60, 60, 60), 0.45)
    ch.legend([("circular navigation", MODULE_COLOURS["circle"]), ("goal-directed", MODULE_COLOURS["goal"]),
               ("obstacle avoidance", MODULE_COLOURS["avoid"]), ("obstacle vessel", OBSTACLE_COLOUR),
               ("buoy / orbit", BUOY_COLOUR)], top_left=(ch.size - 190, header + 22))
    ch.text("north up, grid 10 m", (12, ch.image.shape[0] - 12), (120, 120, 120), 0.45)
    return ch
