"""North-up mission charts drawn with OpenCV (a runtime dependency; no matplotlib needed).

:func:`mission_chart` draws the paper's Figure 21: the own ship's track coloured by
the module that steered each stretch (circle blue, goal-directed yellow, avoidance
red), obstacle tracks labelled with their closest approach, buoys with their orbits drawn
over the track, home, a grid with its metres on the axes, a scale bar, lat/lon at two
corners, time marks along the track and a legend; the header's lines wrap to the width.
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

    @property
    def hi(self) -> np.ndarray:
        return self.lo + (self.size - 2 * self.margin) / self.scale

    def grid(self, step_m: float | None = None) -> float:
        """Grid lines every ``step_m`` (None: 5, 10, 20, 50 … m, whichever gives 4–10 lines), their
        metres written along the bottom and left margins; returns the step."""
        span = float(self.hi[0] - self.lo[0])
        step_m = step_m or next((s for s in (1, 2, 5, 10, 20, 50, 100, 200, 500, 1000) if span / s <= 10), 2000)
        hi, grey = self.hi, (150, 150, 150)
        for g in np.arange(np.ceil(self.lo[0] / step_m) * step_m, hi[0] + 1e-9, step_m):
            cv2.line(self.image, self.px((g, self.lo[1])), self.px((g, hi[1])), GRID_COLOUR, 1)
            x, y = self.px((g, self.lo[1]))
            self.text(f"{g + 0.0:g}", (x - 8, y + 16), grey, 0.38)
        for g in np.arange(np.ceil(self.lo[1] / step_m) * step_m, hi[1] + 1e-9, step_m):
            cv2.line(self.image, self.px((self.lo[0], g)), self.px((hi[0], g)), GRID_COLOUR, 1)
            x, y = self.px((self.lo[0], g))
            self.text(f"{g + 0.0:g}", (max(2, x - 40), y + 4), grey, 0.38)
        return step_m

    def scale_bar(self, length_m: float) -> None:
        """A bar of ``length_m`` at the bottom right, labelled."""
        y = self.image.shape[0] - 16
        x1 = self.size - 20
        x0 = x1 - int(round(length_m * self.scale))
        cv2.line(self.image, (x0, y), (x1, y), (0, 0, 0), 2)
        for x in (x0, x1):
            cv2.line(self.image, (x, y - 4), (x, y + 4), (0, 0, 0), 2)
        self.text(f"{length_m:g} m", (x0, y - 8), (0, 0, 0), 0.42)

    def corners_geodetic(self, origin) -> None:
        """Latitude and longitude of the plot's north-west and south-east corners (``origin``: the
        local frame's (lat, lon))."""
        from runtime.conventions import enu_to_geodetic
        grey = (120, 120, 120)
        for (x, y), (dx, dy) in (((self.lo[0], self.hi[1]), (4, 16)), ((self.hi[0], self.lo[1]), (-190, -6))):
            lat, lon = enu_to_geodetic(float(x), float(y), *origin)
            px, py = self.px((x, y))
            self.text(f"{float(lat):.6f}, {float(lon):.6f}", (px + dx, py + dy), grey, 0.38)

    def time_marks(self, marks, every_s: float = 30.0) -> None:
        """A dot and the time (s) on the track every ``every_s``: ``marks`` rows (t, x, y)."""
        next_t = None
        for t, x, y in marks:
            if next_t is None:
                next_t = (t // every_s + 1) * every_s
            if t >= next_t:
                p = self.px((x, y))
                cv2.circle(self.image, p, 3, (0, 0, 0), -1, cv2.LINE_AA)
                self.text(f"{t:.0f} s", (p[0] + 5, p[1] - 5), (70, 70, 70), 0.38)
                next_t += every_s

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


def wrap(text: str, width_px: int, scale: float = 0.45) -> list[str]:
    """``text`` in lines that fit ``width_px`` in the chart's font."""
    words, lines, line = str(text).split(), [], ""
    for w in words:
        trial = f"{line} {w}".strip()
        if line and cv2.getTextSize(trial, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)[0][0] > width_px:
            lines.append(line)
            line = w
        else:
            line = trial
    return lines + ([line] if line else [])


def mission_chart(track, buoys, home_xy, obstacles=(), title: str = "", lines=(), *, obstacle_labels=(),
                  time_marks=(), origin=None) -> Chart:
    """Figure 21: ``track`` rows (x, y, module); ``buoys`` rows (id, x, y, orbit_radius);
    ``obstacles`` a list of (N, 2) tracks, ``obstacle_labels`` a text for each (its name and
    closest approach); ``lines`` extra text under the title (wrapped); ``time_marks`` rows
    (t, x, y) of the track for a mark every 30 s; ``origin`` (lat, lon) of the local frame for
    the corners' coordinates; ``home_xy`` None: no home marker (a chart zoomed on part of a
    mission)."""
    xy = np.array([(t[0], t[1]) for t in track], float).reshape(-1, 2)
    pts = [xy] + ([] if home_xy is None else [np.array(home_xy, float).reshape(1, 2)])
    pts += [np.array([[b[1] - b[3], b[2] - b[3]], [b[1] + b[3], b[2] + b[3]]]) for b in buoys]
    pts += [np.asarray(o, float).reshape(-1, 2) for o in obstacles if len(o)]
    size_px = 800
    title_lines = wrap(title, size_px - 24, 0.55)
    sub_lines = [w for line in lines for w in wrap(line, size_px - 24)]
    header = 8 + 20 * len(title_lines) + 18 * len(sub_lines)
    ch = Chart(np.vstack(pts), size_px=size_px, header_px=header)
    step = ch.grid()
    ch.scale_bar(step)
    if origin is not None:
        ch.corners_geodetic(origin)
    for k, o in enumerate(obstacles):
        ch.polyline(o, OBSTACLE_COLOUR, 1)
        if len(o):
            ch.circle(o[-1], C.OBSTACLE_RADIUS_M, OBSTACLE_COLOUR, -1)
            if k < len(obstacle_labels) and obstacle_labels[k]:
                p = ch.px(o[-1])
                ch.text(str(obstacle_labels[k]), (p[0] + 7, p[1] + 14), OBSTACLE_COLOUR, 0.42)
    # track in runs of one module
    start = 0
    for i in range(1, len(track) + 1):
        if i == len(track) or track[i][2] != track[start][2]:
            seg = xy[max(start - 1, 0):i]
            ch.polyline(seg, MODULE_COLOURS.get(track[start][2], (0, 0, 0)), 2)
            start = i
    for bid, bx, by, radius in buoys:   # over the track, so that a visited orbit stays visible
        ch.circle((bx, by), radius, BUOY_COLOUR, 1)
        ch.circle((bx, by), C.BUOY_RADIUS_M, BUOY_COLOUR, -1)
        ch.text(str(bid), (ch.px((bx, by))[0] + 8, ch.px((bx, by))[1] - 8), BUOY_COLOUR)
    ch.time_marks(time_marks)
    if home_xy is not None:
        hp = ch.px(home_xy)
        cv2.drawMarker(ch.image, hp, (0, 0, 0), cv2.MARKER_TRIANGLE_UP, 14, 2)
        ch.text("home", (hp[0] + 10, hp[1] + 16))
    for k, line in enumerate(title_lines):
        ch.text(line, (12, 20 + 20 * k), (0, 0, 0), 0.55)
    for k, line in enumerate(sub_lines):
        ch.text(line, (12, 20 + 20 * len(title_lines) + 18 * k), (60, 60, 60), 0.45)
    ch.legend([("circular navigation", MODULE_COLOURS["circle"]), ("goal-directed", MODULE_COLOURS["goal"]),
               ("obstacle avoidance", MODULE_COLOURS["avoid"]), ("obstacle vessel", OBSTACLE_COLOUR),
               ("buoy / orbit", BUOY_COLOUR)], top_left=(ch.size - 190, header + 22))
    ch.text(f"north up; grid {step:g} m, metres east and north of the mission's origin", (12, ch.image.shape[0] - 12),
            (120, 120, 120), 0.42)
    return ch
