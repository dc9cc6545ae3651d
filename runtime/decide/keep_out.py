"""The keep-out: a hard constraint over whichever module steers (MOOS-IvP style, apart from
the behaviours that bid for the helm).

No module may hold a course over ground that passes a known buoy's centre — the target too,
masked or not — closer than :attr:`DecideConfig.keep_out_pass_m` within
:attr:`DecideConfig.keep_out_lookahead_m` ahead, as the course is now or as it will be after
:attr:`DecideConfig.keep_out_lag_s` at the present yaw rate. When one would, the constraint
orders full rudder away from that buoy and holds it until the course passes
:attr:`DecideConfig.keep_out_release_m` wider (or the buoy is no longer ahead). It needs only
the pose and the mission, never the radar, so it also acts on blind ticks.

Vessels (:func:`vessel_keep_out_turn`): the same test on the velocity relative to each
confirmed vessel track — a closest approach under :attr:`DecideConfig.keep_out_vessel_pass_m`
within :attr:`DecideConfig.keep_out_vessel_horizon_s` — for a boat making way: the last
resort (rules 2(b), 17(b)) when the module steering does not clear a vessel. Where a buoy and
a vessel both threaten, the one met sooner is turned from.

Why: the avoidance policy was trained on vessels in open water and never saw a buoy; in a
clockwise orbit the buoy lies on the starboard hand and the policy's trained starboard turn
for a head-on vessel leads into it (docs/results.md measures it with
``bench/bench_keepout.py``).
"""

from __future__ import annotations

import numpy as np

from runtime.conventions import RUDDER_LIMIT_RAD
from runtime.decide.geometry import course_after_lag, pass_geometry
from runtime.decide.plan import BoatState, DecideConfig, KeepOutTurn, MissionPlan

STEERAGE_WAY_MPS = 0.5
"""Steerage way: the vessel keep-out acts only for a boat this fast, whose rudder turns it off
its course; the rudder of a boat at rest turns it on the spot, or not at all."""
DEAD_AHEAD_M = 0.5
"""A course passing a buoy's centre closer than this has it dead ahead: the keep-out turns the
way the boat already turns (a swing under way clears sooner than one reversed) — unless the
buoy lies inside the circle that turn describes, which the swing would only go round."""


def keep_out_turn(boat_xy, velocity_xy, yaw_rate_rps: float, buoys_xy, pass_m: float, lookahead_m: float,
                  only: int | None = None) -> tuple[int, float] | None:
    """The nearest-ahead known buoy that the course over ground ``velocity_xy`` runs into —
    passing its centre closer than ``pass_m`` within ``lookahead_m`` ahead — and the rudder sign that
    turns away from it (+1 port: the buoy lies on the starboard side of the course), or None.
    ``only``: look at that buoy alone (a latched turn checking its release)."""
    speed = float(np.hypot(*velocity_xy))
    if speed < 0.2 or not len(buoys_xy):
        return None      # a boat that is not making way runs into nothing
    hit = None
    for k, centre in enumerate(np.asarray(buoys_xy, float)):
        if only is not None and k != only:
            continue
        ahead, passing = pass_geometry(boat_xy, velocity_xy, centre)
        if 0.0 < ahead < lookahead_m and passing < pass_m and (hit is None or ahead < hit[0]):
            rel = centre - np.asarray(boat_xy, float)
            side = float(velocity_xy[0] * rel[1] - velocity_xy[1] * rel[0])   # + : buoy to port
            if (passing < DEAD_AHEAD_M and abs(yaw_rate_rps) > 0.05) or side == 0.0:
                sign = 1.0 if yaw_rate_rps >= 0.0 else -1.0      # dead ahead: keep turning the way it turns,
                if inside_turn(boat_xy, velocity_xy, yaw_rate_rps, centre):   # or out of the circle round it
                    sign = -sign
            else:
                sign = -1.0 if side > 0.0 else 1.0
            hit = (ahead, k, sign)
    return None if hit is None else (hit[1], hit[2])


def inside_turn(boat_xy, velocity_xy, yaw_rate_rps: float, point_xy) -> bool:
    """Does ``point_xy`` lie inside the circle the boat describes at its present speed and yaw
    rate (radius speed/|r|, centre abeam on the side it turns to)?"""
    speed = float(np.hypot(*velocity_xy))
    if abs(yaw_rate_rps) < 1e-6 or speed < 1e-9:
        return False
    radius = speed / abs(yaw_rate_rps)
    left = np.array([-velocity_xy[1], velocity_xy[0]], float) / speed
    centre = np.asarray(boat_xy, float) + (radius if yaw_rate_rps > 0 else -radius) * left
    return float(np.hypot(*(np.asarray(point_xy, float) - centre))) < radius


EITHER_SIDE_M = 1.5
"""A vessel whose relative course passes closer than this is met nearly end on: a turn either
way clears it about as soon, and the vessel keep-out turns to starboard (rules 14, 15)."""


def vessel_keep_out_turn(boat_xy, velocity_xy, yaw_rate_rps: float, tracks, pass_m: float, horizon_s: float,
                         only: str | None = None) -> tuple[str, float, float] | None:
    """The soonest confirmed vessel track that the course over ground ``velocity_xy`` would pass
    closer than ``pass_m`` (centres, relative motion: :func:`keep_out_turn` on the velocity
    relative to the vessel) within ``horizon_s``: (track id, rudder sign away from it, time to
    its closest approach), or None; a relative course passing closer than :data:`EITHER_SIDE_M`
    turns to starboard. ``only``: that track alone."""
    hit = None
    for t in tracks:
        if not (t.is_vessel and t.confirmed) or (only is not None and t.track_id != only):
            continue
        rel_v = (velocity_xy[0] - t.vx_mps, velocity_xy[1] - t.vy_mps)
        closing_mps = float(np.hypot(*rel_v))
        turn = keep_out_turn(boat_xy, rel_v, yaw_rate_rps, [(t.x_m, t.y_m)], pass_m, horizon_s * closing_mps)
        if turn is not None:
            ahead, passing = pass_geometry(boat_xy, rel_v, (t.x_m, t.y_m))
            sign = -1.0 if passing < EITHER_SIDE_M else turn[1]
            if hit is None or ahead / closing_mps < hit[2]:
                hit = (t.track_id, sign, ahead / closing_mps)
    return hit


class KeepOut:
    """The latched keep-out turn: :meth:`check` once per tick with the module that steers."""

    def __init__(self, plan: MissionPlan, cfg: DecideConfig):
        self.plan, self.cfg = plan, cfg
        self.turn: tuple[int | str, float] | None = None
        """(buoy index or vessel track id, rudder sign) of the turn in progress, or None."""
        self.turns = 0
        """Turns started so far (a mission figure)."""

    def reset(self) -> None:
        self.turn = None

    def _hit(self, boat: BoatState, tracks, release_m: float = 0.0, only: int | str | None = None):
        """(buoy index or track id, rudder sign) of the soonest obstacle the course runs into."""
        cfg = self.cfg
        making_way = np.hypot(boat.vx_mps, boat.vy_mps) >= STEERAGE_WAY_MPS
        for p, v in course_after_lag(boat, cfg.keep_out_lag_s):   # after the lag first: its side is the one
            hits = []                                              # the boat will be on
            if only is None or isinstance(only, int):
                hit = keep_out_turn(p, v, boat.yaw_rate_rps, self.plan.buoy_xy, cfg.keep_out_pass_m + release_m,
                                    cfg.keep_out_lookahead_m, only)
                if hit is not None:
                    speed = max(float(np.hypot(*v)), 1e-6)
                    hits.append((pass_geometry(p, v, self.plan.buoy_xy[hit[0]])[0] / speed, hit))
            if cfg.keep_out_vessels and making_way and not isinstance(only, int):
                vessel = vessel_keep_out_turn(p, v, boat.yaw_rate_rps, tracks, cfg.keep_out_vessel_pass_m + release_m,
                                              cfg.keep_out_vessel_horizon_s, only)
                if vessel is not None:
                    hits.append((vessel[2], vessel[:2]))
            if hits:
                return min(hits, key=lambda h: h[0])[1]
        return None

    def _name(self, key: int | str) -> str:
        return f"buoy {self.plan.buoy_ids[key]}" if isinstance(key, int) else f"vessel {key}"

    def check(self, boat: BoatState, module: str, events: list[str], tracks=None) -> KeepOutTurn | None:
        """The turn away from a known buoy, or a tracked vessel, that ``module``'s course runs
        into, or None when clear. ``tracks`` None: no radar picture (a blind tick), buoys only;
        a turn off a vessel then ends, the rudder amidships as the blind rule has it."""
        cfg = self.cfg
        if not cfg.keep_out:
            return None
        if self.turn is not None and tracks is None and isinstance(self.turn[0], str):
            events.append(f"keep-out: {self._name(self.turn[0])} is not tracked while the radar is blind: "
                          "the rudder amidships")
            self.turn = None
        if self.turn is not None:
            key, _ = self.turn
            if self._hit(boat, tracks or (), cfg.keep_out_release_m, only=key) is None:
                self.turn = None
                events.append(f"keep-out: course clear of {self._name(key)}, "
                              + ("the rudder amidships again" if module == "blind" else f"{module} steers again"))
        if self.turn is None:
            hit = self._hit(boat, tracks or ())
            if hit is None:
                return None
            self.turn = hit
            self.turns += 1
            key, sign = hit
            events.append(f"keep-out: the {module} course runs into {self._name(key)}: "
                          f"full rudder to {'port' if sign > 0 else 'starboard'}")
        key, sign = self.turn
        if isinstance(key, int):
            return KeepOutTurn(key, sign * RUDDER_LIMIT_RAD)
        return KeepOutTurn(None, sign * RUDDER_LIMIT_RAD, track_id=key)
