"""How an obstacle vessel behaves towards the own ship: one model for every simulator.

The training environment (:mod:`training.avoid_env`), the in-process closed loop
(:func:`sitl.closed_loop.fly`) and the world simulator (:class:`sitl.world_truth.World`)
move their vessels through :func:`steer`: pure and vectorised over ``(N worlds, M vessels)``.
Each step it reads the own ship's true position and velocity over ground, classifies the
encounter *from the vessel's point of view* (:func:`encounter_role`) and returns the
vessel's velocity for the next interval. Positions are then integrated by the caller.

=============  ==========================================================================
behaviour      what the vessel does
=============  ==========================================================================
``hold``       holds course and speed, whatever happens (the scripted obstacles of §4.2.3;
               its velocity is never touched, so trajectories are bit-for-bit as before)
``give_way``   keeps out of the way where COLREGs make it the give-way vessel (rule 14
               head-on, rule 15 crossing with the own ship on its starboard side, rule 13
               overtaking the own ship) and stands on otherwise (rule 17(a)(i)); its role
               is judged when a risk of collision first appears and kept until it is past
               and clear (rules 7, 13(d)). It acts early (rule 16: TCPA ≤ ``action_tcpa_s``,
               range ≤ ``action_range_m``, while the CPA is under ``safe_cpa_m``) and substantially (rule 8(b): a starboard
               turn of at least ``turn_rad``, larger in ``turn_step_rad`` steps up to
               ``max_turn_rad`` until the CPA opens to ``safe_cpa_m``, else the largest
               turn and ``slow_speed_fraction`` of its speed), and resumes its course once
               past and clear (rule 8(d)): when its own course would no longer bring it
               within ``safe_cpa_m + clear_margin_m`` of the own ship
``late``       judges its role as early, but gives way only when very close (TCPA ≤ 2 s,
               range ≤ 8 m)
``ignore``     never gives way, even where it must: holds course and speed (moves as
               ``hold``; the name says what a case means by it)
=============  ==========================================================================

Angles are ENU radians (counter-clockwise from east): a starboard turn *lowers* the course.
A course change is rate-limited to ``turn_rate_rps``; speed changes at once.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from runtime.conventions import wrap_angle
from runtime.tracking import closest_point_of_approach

BEHAVIOURS = ("hold", "give_way", "late", "ignore")
"""The behaviours a scenario's ``behaviour:`` key and :data:`PRESETS` know."""

HEAD_ON_BEARING_RAD = math.radians(15.0)
"""Rule 14(b): the other vessel "ahead or nearly ahead": within this of the bow."""
HEAD_ON_COURSE_RAD = math.radians(20.0)
"""Rule 14(a): "reciprocal or nearly reciprocal courses": within this of opposite."""
ABAFT_THE_BEAM_RAD = math.radians(112.5)
"""Rule 13(b): coming up "from a direction more than 22.5 degrees abaft her beam"."""
STOPPED_SPEED_MPS = 0.1
"""An own ship slower than this has no course to classify by: a moving vessel keeps clear of it."""

# roles of a vessel towards the own ship (:func:`encounter_role`)
HEAD_ON, CROSSING_GIVE_WAY, CROSSING_STAND_ON, OVERTAKING, OVERTAKEN, OWN_STOPPED = range(6)
NO_ROLE = -1
GIVE_WAY_ROLES = (HEAD_ON, CROSSING_GIVE_WAY, OVERTAKING, OWN_STOPPED)


@dataclass(frozen=True)
class TrafficBehaviour:
    """One vessel's behaviour (module table). Distances centre to centre, in metres."""

    name: str = "hold"
    gives_way: bool = False
    """False: holds course and speed always (``hold``, ``ignore``)."""
    assess_tcpa_s: float = 20.0
    """Rule 7: a closest approach under ``safe_cpa_m`` this soon is a risk of collision …"""
    assess_range_m: float = 50.0
    """… with the own ship this close; the vessel's role is fixed then (rules 13(d), 17)."""
    action_tcpa_s: float = 20.0
    """Rule 16 "early action": a give-way vessel acts once the time to the CPA falls to this …"""
    action_range_m: float = 50.0
    """… and the own ship is this close."""
    safe_cpa_m: float = 4.0
    """A closest approach under this is a risk of collision (rule 7); action opens it to this."""
    clear_margin_m: float = 1.0
    """Rule 8(d) "past and clear": the course is resumed when it would pass this beyond ``safe_cpa_m``."""
    turn_rad: float = math.radians(40.0)
    """Rule 8(b): the smallest course change, "large enough to be readily apparent"."""
    turn_step_rad: float = math.radians(15.0)
    max_turn_rad: float = math.radians(90.0)
    slow_speed_fraction: float = 0.5
    """Rule 8(e): when no turn opens the CPA, the largest turn at this share of the speed."""
    turn_rate_rps: float = math.radians(60.0)
    """How fast the course swings (a 1.5 m vessel at 1 m/s on a 1 m radius); inf: at once."""


PRESETS = {
    "hold": TrafficBehaviour("hold"),
    "give_way": TrafficBehaviour("give_way", gives_way=True),
    "late": TrafficBehaviour("late", gives_way=True, action_tcpa_s=2.0, action_range_m=8.0),
    "ignore": TrafficBehaviour("ignore"),
}
"""The behaviours by name (:data:`BEHAVIOURS`)."""


def behaviour(name_or_behaviour: str | TrafficBehaviour) -> TrafficBehaviour:
    """A preset by name (:data:`PRESETS`), or the behaviour itself."""
    if isinstance(name_or_behaviour, TrafficBehaviour):
        return name_or_behaviour
    if name_or_behaviour not in PRESETS:
        raise ValueError(f"unknown traffic behaviour {name_or_behaviour!r}; expected one of {BEHAVIOURS}")
    return PRESETS[name_or_behaviour]


@dataclass
class BehaviourArrays:
    """The fields of :class:`TrafficBehaviour` as arrays of shape (N, M), one vessel each."""

    gives_way: np.ndarray
    assess_tcpa_s: np.ndarray
    assess_range_m: np.ndarray
    action_tcpa_s: np.ndarray
    action_range_m: np.ndarray
    safe_cpa_m: np.ndarray
    clear_margin_m: np.ndarray
    turn_rad: np.ndarray
    turn_step_rad: np.ndarray
    max_turn_rad: np.ndarray
    slow_speed_fraction: np.ndarray
    turn_rate_rps: np.ndarray

    def take(self, index) -> "BehaviourArrays":
        """The vessels at ``index`` (fancy indexing of the leading axes)."""
        return BehaviourArrays(*(getattr(self, f.name)[index] for f in fields(self)))

    @classmethod
    def of(cls, behaviours) -> "BehaviourArrays":
        """From a nested (N, M) sequence of behaviours or preset names."""
        rows = [[behaviour(b) for b in row] for row in behaviours]
        return cls(**{f.name: np.array([[getattr(b, f.name) for b in row] for row in rows],
                                       dtype=bool if f.name == "gives_way" else float).reshape(len(rows), -1)
                      for f in fields(cls)})


@dataclass
class TrafficState:
    """Vessels (N, M): where they head and how fast now, and what they would do unhindered.

    ``velocity_xy`` (N, M, 2) is what positions are integrated with; it changes only when
    :func:`steer` changes the course or speed (a ``hold`` vessel keeps its array values)."""

    velocity_xy: np.ndarray
    course_rad: np.ndarray
    speed_mps: np.ndarray
    nominal_course_rad: np.ndarray
    nominal_speed_mps: np.ndarray
    target_course_rad: np.ndarray
    target_speed_mps: np.ndarray
    manoeuvring: np.ndarray
    """True from the start of a give-way manoeuvre until the vessel is past and clear."""
    role: np.ndarray
    """Its role (:func:`encounter_role`) in the present risk of collision; ``NO_ROLE`` when none."""

    @classmethod
    def of(cls, velocity_xy) -> "TrafficState":
        """Vessels steaming at ``velocity_xy`` (N, M, 2), which is also their intended course and speed."""
        v = np.array(velocity_xy, dtype=float)
        course, speed = np.arctan2(v[..., 1], v[..., 0]), np.hypot(v[..., 0], v[..., 1])
        return cls(v, course, speed, course.copy(), speed.copy(), course.copy(), speed.copy(),
                   np.zeros(course.shape, dtype=bool), np.full(course.shape, NO_ROLE))

    def put(self, index, velocity_xy) -> None:
        """Restart the vessels at ``index`` (into the leading axes) steaming at ``velocity_xy``."""
        fresh = TrafficState.of(np.asarray(velocity_xy, float))
        for f in fields(self):
            getattr(self, f.name)[index] = getattr(fresh, f.name)

    def take(self, index) -> "TrafficState":
        return TrafficState(*(getattr(self, f.name)[index] for f in fields(self)))


def encounter_role(vessel_xy, course_rad, own_xy, own_velocity_xy) -> np.ndarray:
    """The vessel's role towards the own ship, from its own point of view (COLREGs). Arrays
    broadcast together: positions and the own ship's velocity over ground (…, 2), course (…).


    ==================  =====================================================  ==========
    role                geometry                                               duty
    ==================  =====================================================  ==========
    ``HEAD_ON``         own ship within 15° of its bow, courses within 20° of  give way
                        reciprocal (rule 14)
    ``OVERTAKING``      it is more than 22.5° abaft the own ship's beam        give way
                        (rule 13)
    ``OVERTAKEN``       the own ship is more than 22.5° abaft its beam         stand on
    ``CROSSING_GIVE_WAY``  the own ship on its starboard side (rule 15)        give way
    ``CROSSING_STAND_ON``  the own ship on its port side (rule 17)             stand on
    ``OWN_STOPPED``     the own ship slower than 0.1 m/s                       keep clear
    ==================  =====================================================  ==========
    """
    xy, own, own_v = (np.asarray(a, float) for a in (vessel_xy, own_xy, own_velocity_xy))
    to_own = own - xy
    bearing_of_own = wrap_angle(np.arctan2(to_own[..., 1], to_own[..., 0]) - course_rad)  # + to port
    own_course = np.arctan2(own_v[..., 1], own_v[..., 0])
    bearing_from_own = wrap_angle(np.arctan2(-to_own[..., 1], -to_own[..., 0]) - own_course)
    reciprocal = np.abs(wrap_angle(own_course - course_rad - math.pi)) <= HEAD_ON_COURSE_RAD
    role = np.where(bearing_of_own < 0.0, CROSSING_GIVE_WAY, CROSSING_STAND_ON)
    role = np.where(np.abs(bearing_of_own) > ABAFT_THE_BEAM_RAD, OVERTAKEN, role)
    role = np.where(np.abs(bearing_from_own) > ABAFT_THE_BEAM_RAD, OVERTAKING, role)
    role = np.where((np.abs(bearing_of_own) <= HEAD_ON_BEARING_RAD) & reciprocal, HEAD_ON, role)
    return np.where(np.hypot(own_v[..., 0], own_v[..., 1]) < STOPPED_SPEED_MPS, OWN_STOPPED, role)


def _manoeuvre(offset_xy, own_v, course_rad, speed_mps, b: BehaviourArrays):
    """(course, speed) of the give-way manoeuvre for vessels at ``offset_xy`` from the own ship:
    the smallest starboard turn from ``turn_rad`` up to ``max_turn_rad`` whose CPA reaches
    ``safe_cpa_m``; failing all, the candidate with the largest CPA, the largest turn slowed
    to ``slow_speed_fraction`` among them."""
    k = np.arange(int(np.ceil(np.max((b.max_turn_rad - b.turn_rad) / b.turn_step_rad, initial=0.0))) + 1)
    turns = np.minimum(b.turn_rad[..., None] + k * b.turn_step_rad[..., None], b.max_turn_rad[..., None])
    turns = np.concatenate([turns, b.max_turn_rad[..., None]], axis=-1)            # (N, M, K + 1)
    speeds = np.concatenate([np.broadcast_to(speed_mps[..., None], turns[..., :-1].shape),
                             (speed_mps * b.slow_speed_fraction)[..., None]], axis=-1)
    courses = course_rad[..., None] - turns
    v = np.stack([speeds * np.cos(courses), speeds * np.sin(courses)], axis=-1)
    cpa, _ = closest_point_of_approach(offset_xy[..., None, :], v - own_v[..., None, :])
    enough = cpa >= b.safe_cpa_m[..., None]
    pick = np.where(enough.any(axis=-1), np.argmax(enough, axis=-1), np.argmax(cpa, axis=-1))
    take = lambda a: np.take_along_axis(a, pick[..., None], axis=-1)[..., 0]  # noqa: E731
    return take(courses), take(speeds)


def steer(state: TrafficState, b: BehaviourArrays, vessel_xy, own_xy, own_velocity_xy,
          dt_s: float) -> TrafficState:
    """The vessels' state for the next ``dt_s`` (module table), given where they are now
    (N, M, 2) and the own ship's true position and velocity over ground (N, 2).

    ======================  ===============================================================
    risk of collision       0 < TCPA ≤ ``assess_tcpa_s``, range ≤ ``assess_range_m``, CPA <
                            ``safe_cpa_m``, present velocities (rule 7)
    role                    :func:`encounter_role` when a risk first appears, then kept
                            until past and clear: a later change of bearing makes an
                            overtaker no crossing vessel, nor a stand-on vessel a give-way
                            one (rules 13(d), 17)
    starts a manoeuvre      gives way by behaviour and role, a risk, not manoeuvring,
                            TCPA ≤ ``action_tcpa_s`` and range ≤ ``action_range_m``
    manoeuvre               :func:`_manoeuvre`, fixed until it ends (rules 8(b), 16)
    ends it, past and       the intended course and speed would pass the own ship at least
    clear                   ``safe_cpa_m + clear_margin_m`` from now on (rule 8(d)); the
                            role is then forgotten
    course                  swings towards the target at ``turn_rate_rps`` at most
    ======================  ===============================================================
    """
    xy = np.asarray(vessel_xy, float)
    own = np.asarray(own_xy, float).reshape(-1, 1, 2)
    own_v = np.broadcast_to(np.asarray(own_velocity_xy, float).reshape(-1, 1, 2), xy.shape)
    offset = xy - own
    cpa, tcpa = closest_point_of_approach(offset, state.velocity_xy - own_v)
    distance = np.linalg.norm(offset, axis=-1)
    risk = (tcpa > 0.0) & (cpa < b.safe_cpa_m) & (tcpa <= b.assess_tcpa_s) & (distance <= b.assess_range_m)
    role = np.where((state.role == NO_ROLE) & risk, encounter_role(xy, state.course_rad, own, own_v), state.role)
    start = (b.gives_way & np.isin(role, GIVE_WAY_ROLES) & ~state.manoeuvring & risk
             & (tcpa <= b.action_tcpa_s) & (distance <= b.action_range_m))
    nominal_v = np.stack([state.nominal_speed_mps * np.cos(state.nominal_course_rad),
                          state.nominal_speed_mps * np.sin(state.nominal_course_rad)], axis=-1)
    clear = closest_point_of_approach(offset, nominal_v - own_v)[0] >= b.safe_cpa_m + b.clear_margin_m
    resume = state.manoeuvring & clear
    target_course = np.where(resume, state.nominal_course_rad, state.target_course_rad)
    target_speed = np.where(resume, state.nominal_speed_mps, state.target_speed_mps)
    if start.any():
        course, speed = _manoeuvre(offset, own_v, state.nominal_course_rad, state.nominal_speed_mps, b)
        target_course, target_speed = np.where(start, course, target_course), np.where(start, speed, target_speed)
    manoeuvring = (state.manoeuvring | start) & ~resume
    error = wrap_angle(target_course - state.course_rad)
    limit = np.where(np.isinf(b.turn_rate_rps), np.inf, b.turn_rate_rps * dt_s)
    reached = np.abs(error) <= limit
    new_course = np.where(reached, np.where(error == 0.0, state.course_rad, target_course),
                          state.course_rad + np.sign(error) * np.where(reached, 0.0, limit))
    changed = (error != 0.0) | (target_speed != state.speed_mps)
    new_v = np.stack([target_speed * np.cos(new_course), target_speed * np.sin(new_course)], axis=-1)
    return TrafficState(np.where(changed[..., None], new_v, state.velocity_xy), new_course,
                        np.where(changed, target_speed, state.speed_mps), state.nominal_course_rad,
                        state.nominal_speed_mps, target_course, target_speed, manoeuvring,
                        np.where(clear & ~manoeuvring, NO_ROLE, role))
