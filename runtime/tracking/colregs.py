"""The encounter with a tracked vessel by COLREGs rules 13–15, from the own ship's point of view.

Angles: the relative bearing β of the target is measured from the own course over ground,
positive to port (ENU, counter-clockwise); the target's aspect α is the bearing of the own
ship from the target, measured from the target's course.

=====================  ==============================================  ===========  ======
encounter              test (first match)                              rule         role
=====================  ==============================================  ===========  ======
``stationary``         target slower than ``STATIONARY_MPS``           (8: keep     give way
                                                                       clear)
``overtaking``         own ship more than 22.5° abaft the target's     13           give way
                       beam (|α| > 112.5°) and closing
``overtaken``          target more than 22.5° abaft the own beam       13, 17       stand on
                       (|β| > 112.5°) and closing
``head_on``            courses within ``HEAD_ON_COURSE_RAD`` of        14           give way
                       reciprocal, target within ``HEAD_ON_BEARING_
                       RAD`` of the bow
``crossing_starboard`` target on the starboard side (β < 0)            15           give way
``crossing_port``      target on the port side (β > 0)                 15, 17       stand on
=====================  ==============================================  ===========  ======

A young track's course is scanty information (rule 7(c)): :func:`role_in_doubt` says whether a
course within its velocity uncertainty (:func:`course_doubt_rad`) would give the other role, and
whether a track that reads as stationary may be a slow vessel making way (``UNDER_WAY_MPS``).

A give-way vessel acts early and substantially, to starboard (rules 8, 16); a stand-on vessel
keeps course and speed (17(a)) and acts only when the give-way vessel's action is absent or
too late (17(b)), and then not to port for a vessel on its own port side (17(c)).
"""

from __future__ import annotations

import math
from dataclasses import replace

from runtime.conventions import wrap_angle
from runtime.tracking.tracker import TargetTrack

ABAFT_BEAM_RAD = math.radians(112.5)
"""22.5° abaft the beam: the boundary of the overtaking sector (rule 13(b))."""
HEAD_ON_COURSE_RAD = math.radians(20.0)
"""Courses this close to reciprocal are "nearly reciprocal" (rule 14)."""
HEAD_ON_BEARING_RAD = math.radians(20.0)
"""… with the target this close to the bow ("ahead or nearly ahead")."""
STATIONARY_MPS = 0.2
UNDER_WAY_MPS = 2 * STATIONARY_MPS
"""A track slower than ``STATIONARY_MPS`` whose speed plus its 1σ uncertainty reaches this may
be a vessel making way, on any course: its encounter is in doubt (:func:`role_in_doubt`)."""

GIVE_WAY, STAND_ON = "give way", "stand on"
ROLE = {"stationary": GIVE_WAY, "overtaking": GIVE_WAY, "overtaken": STAND_ON, "head_on": GIVE_WAY,
        "crossing_starboard": GIVE_WAY, "crossing_port": STAND_ON}
RULES = {"stationary": "rule 8", "overtaking": "rule 13", "overtaken": "rules 13, 17", "head_on": "rule 14",
         "crossing_starboard": "rule 15", "crossing_port": "rules 15, 17"}


def relative_bearing_rad(own_course_rad: float, target: TargetTrack) -> float:
    """β: the target's bearing from the own course, + to port."""
    return float(wrap_angle(target.bearing_rad - own_course_rad))


def aspect_rad(target: TargetTrack, course_offset_rad: float = 0.0) -> float:
    """α: the own ship's bearing from the target, measured from the target's course (turned
    by ``course_offset_rad``)."""
    return float(wrap_angle(target.bearing_rad + math.pi - target.course_rad - course_offset_rad))


def classify(own_course_rad: float, target: TargetTrack, course_offset_rad: float = 0.0) -> str:
    """The encounter (see the module table); ``course_offset_rad`` turns the target's course
    by that much (the classification of a course its track could also have)."""
    if target.speed_mps < STATIONARY_MPS:
        return "stationary"
    course = target.course_rad + course_offset_rad
    beta = relative_bearing_rad(own_course_rad, target)
    closing = target.tcpa_s > 0
    if closing and abs(aspect_rad(target, course_offset_rad)) > ABAFT_BEAM_RAD:
        return "overtaking"
    if closing and abs(beta) > ABAFT_BEAM_RAD:
        return "overtaken"
    reciprocal = abs(float(wrap_angle(course - own_course_rad - math.pi)))
    if reciprocal <= HEAD_ON_COURSE_RAD and abs(beta) <= HEAD_ON_BEARING_RAD:
        return "head_on"
    return "crossing_starboard" if beta < 0 else "crossing_port"


DOUBT_SAMPLES = tuple(k / 4 for k in range(-4, 5))
"""Course offsets tried, as fractions of the doubt (nine, both boundaries included)."""


def course_doubt_rad(target: TargetTrack) -> float:
    """How far either way the target's true course may lie from its track's: the angle its 1σ
    velocity uncertainty subtends at its speed (π when that uncertainty exceeds the speed)."""
    if target.velocity_sigma_mps >= target.speed_mps:
        return math.pi
    return math.asin(target.velocity_sigma_mps / target.speed_mps)


def role_in_doubt(own_course_rad: float, target: TargetTrack, head_on_tcpa_s: float = 0.0) -> bool:
    """Would a course within :func:`course_doubt_rad` of the track's change the own ship's role
    (give way ↔ stand on)? Or, for a track that reads as stationary (rule 8: keep clear), would
    the vessel making way that its speed uncertainty allows (``UNDER_WAY_MPS``), on any course?
    Then the encounter is not yet known: rule 7(c), no assumption on scanty radar information.
    A target ahead (within ``HEAD_ON_BEARING_RAD`` of the bow) and closer in time than
    ``head_on_tcpa_s`` is not in doubt: in doubt whether she meets it head-on, with no time
    left to watch, a vessel assumes she does (rule 14(c))."""
    if abs(relative_bearing_rad(own_course_rad, target)) <= HEAD_ON_BEARING_RAD and target.tcpa_s < head_on_tcpa_s:
        return False
    doubt = course_doubt_rad(target)
    roles = {ROLE[classify(own_course_rad, target, doubt * k)] for k in DOUBT_SAMPLES}
    fastest_mps = target.speed_mps + target.velocity_sigma_mps
    if target.speed_mps < STATIONARY_MPS and fastest_mps >= UNDER_WAY_MPS:
        # at rest by its track, or making way at up to speed + 1σ on a course not yet known
        course = target.course_rad
        moving = replace(target, vx_mps=fastest_mps * math.cos(course), vy_mps=fastest_mps * math.sin(course))
        roles |= {ROLE[classify(own_course_rad, moving, math.pi * k)] for k in DOUBT_SAMPLES}
    return len(roles) > 1

