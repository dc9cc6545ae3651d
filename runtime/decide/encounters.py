"""When avoidance starts and ends, decided on radar target tracks (:mod:`runtime.tracking`).

The avoidance policy keeps its job and its radar-image input (§3.4); this module decides
when it runs. Per confirmed vessel track, whatever else is nearer:

===================  ======================================================================
rule                 what the unit does
===================  ======================================================================
danger               CPA < :attr:`DecideConfig.safe_cpa_m` within
                     :attr:`DecideConfig.action_horizon_s` (0 < TCPA), on a track the last
                     scan updated
give way             (head-on, crossing from starboard, overtaking, a stationary target:
                     :mod:`runtime.tracking.colregs`; a known buoy on a course into it, as
                     in the ``range`` trigger) a danger starts avoidance at once
stand on             (crossing from port, being overtaken) the mission module keeps course
                     and speed while the give-way vessel acts; avoidance starts only when the
                     danger remains with TCPA below :attr:`DecideConfig.stand_on_act_tcpa_s`
                     or range below :attr:`DecideConfig.stand_on_act_range_m` (rule 17(b)),
                     and is then never flown mirrored (a turn to port, 17(c))
role in doubt        a track whose course is too uncertain to tell give way from stand on
                     (:func:`runtime.tracking.colregs.role_in_doubt`: a young track) is
                     watched as a stand-on danger is until its role is known (rule 7(c): no
                     assumption on scanty radar information)
imminent             a confirmed track, or an untracked return on two scans in a row, inside
                     :attr:`DecideConfig.imminent_range_m` and closing: avoidance at once
end                  every vessel track (coasting ones too) is safe or opening — on the
                     present course and on the course the mission module would resume
                     (:func:`resume_course_rad`) — and no untracked return is imminent
===================  ======================================================================

Every start names the track it was made on, its encounter and the rule.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from runtime import observations as ob
from runtime.decide.plan import CIRCLE, BoatState, DecideConfig, MissionPlan
from runtime.decide.state import DecideState
from runtime.tracking import CONFIRMED, TargetTrack
from runtime.tracking.colregs import GIVE_WAY, ROLE, RULES, STAND_ON, classify, course_doubt_rad, role_in_doubt
from runtime.tracking.tracker import relative_cpa


@dataclass(frozen=True)
class Assessment:
    """One vessel track judged against the own ship."""

    track: TargetTrack
    encounter: str
    role: str
    danger: bool
    in_doubt: bool = False
    """A danger whose track's course could give the other role (:func:`role_in_doubt`)."""

    def describe(self) -> str:
        t = self.track
        return (f"{t.track_id} ({self.encounter.replace('_', ' ')}, {RULES.get(self.encounter, 'rule 8')}: "
                f"CPA {t.cpa_m:.1f} m in {t.tcpa_s:.1f} s, range {t.range_m:.1f} m)")


def is_danger(cfg: DecideConfig, cpa_m: float, tcpa_s: float) -> bool:
    return cpa_m < cfg.safe_cpa_m and 0.0 < tcpa_s < cfg.action_horizon_s


def is_clear(cfg: DecideConfig, cpa_m: float, tcpa_s: float) -> bool:
    """Safe and staying so: opening, or passing at least the safe CPA plus the release margin."""
    return tcpa_s <= 0.0 or cpa_m >= cfg.safe_cpa_m + cfg.release_cpa_margin_m


KNOWN_BUOY = "known_buoy"


def assess(cfg: DecideConfig, boat: BoatState, tracks, masked_buoys=()) -> list[Assessment]:
    """Every confirmed vessel track, and every known buoy in sight except ``masked_buoys`` (the
    one being approached or circled, the one being left): a buoy is a danger when the course
    passes its centre closer than :attr:`DecideConfig.static_pass_m` within
    :attr:`DecideConfig.static_horizon_s` — its CPA and TCPA, since it does not move."""
    course = ob.course_over_ground(boat.vx_mps, boat.vy_mps, boat.heading_rad)
    out = []
    for t in tracks:
        if t.is_vessel and t.confirmed:
            enc = classify(course, t)
            danger = t.status == CONFIRMED and is_danger(cfg, t.cpa_m, t.tcpa_s)   # the doubt matters for a danger
            out.append(Assessment(t, enc, ROLE[enc], danger,
                                  danger and role_in_doubt(course, t, cfg.head_on_doubt_tcpa_s)))
        elif not t.is_vessel and t.buoy_index not in masked_buoys:
            danger = t.cpa_m < cfg.static_pass_m and 0.0 < t.tcpa_s < cfg.static_horizon_s
            out.append(Assessment(t, KNOWN_BUOY, GIVE_WAY, danger))
    return out


def resume_course_rad(s: DecideState, plan: MissionPlan, boat: BoatState) -> float:
    """The course the mission module would take if avoidance ended now: along the orbit (in the
    sense it is flown) when the boat is near the buoy it circles, else towards its target."""
    target = s.target_xy(plan)
    bearing, d = ob.goal_bearing(boat.x_m, boat.y_m, target[0], target[1])
    bearing = float(bearing)
    if s.phase == CIRCLE and abs(float(d) - float(plan.orbit_radius_m[s.buoy_index])) < 1.5:
        wanted = plan.direction(s.buoy_index)
        sense = wanted if wanted != "either" else (s.preferred_sense or
                                                   ("ccw" if s.orbit.theta_total_rad > 0 else "cw"))
        return bearing + (math.pi / 2 if sense == "cw" else -math.pi / 2)
    return bearing


def avoidance_start(s: DecideState, cfg: DecideConfig, boat: BoatState, assessments: list[Assessment],
                    untracked_imminent: bool, events: list[str]) -> Assessment | str | None:
    """The assessment avoidance starts for, ``"untracked"`` for an imminent untracked return, or
    None; a stand-on decision is announced once per track."""
    imminent = [a for a in assessments if a.track.is_vessel and a.track.status == CONFIRMED
                and a.track.range_m < cfg.imminent_range_m and a.track.tcpa_s > 0]
    if imminent:
        return min(imminent, key=lambda a: a.track.range_m)
    dangers = sorted((a for a in assessments if a.danger), key=lambda a: a.track.tcpa_s)
    for a in dangers:
        if (a.role != STAND_ON and not a.in_doubt) or a.track.tcpa_s < cfg.stand_on_act_tcpa_s \
                or a.track.range_m < cfg.stand_on_act_range_m:
            return a
        if a.in_doubt and (a.track.track_id, "doubt") not in s.standing_on:
            s.standing_on.add((a.track.track_id, "doubt"))
            events.append(f"watching {a.describe()}: its course (±{math.degrees(course_doubt_rad(a.track)):.0f}°) "
                          f"leaves its encounter in doubt, course and speed kept (rule 7(c))")
        elif not a.in_doubt and a.track.track_id not in s.standing_on:
            s.standing_on.add(a.track.track_id)
            events.append(f"standing on for {a.describe()}: course and speed kept while it gives way")
    return "untracked" if untracked_imminent else None


def avoidance_may_end(s: DecideState, plan: MissionPlan, cfg: DecideConfig, boat: BoatState,
                      assessments: list[Assessment], untracked_imminent: bool) -> bool:
    """True when every vessel track is clear on the present course and on the resume course."""
    if untracked_imminent:
        return False
    speed = max(math.hypot(boat.vx_mps, boat.vy_mps), 0.5)
    resume = resume_course_rad(s, plan, boat)
    own_resumed = (boat.x_m, boat.y_m, speed * math.cos(resume), speed * math.sin(resume))
    for a in assessments:
        t = a.track
        if a.encounter == KNOWN_BUOY:
            if a.danger:
                return False
            continue
        if not is_clear(cfg, t.cpa_m, t.tcpa_s):
            return False
        if not is_clear(cfg, *relative_cpa(t.x_m, t.y_m, t.vx_mps, t.vy_mps, own_resumed)):
            return False
    return True
