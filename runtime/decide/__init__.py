"""Decide-and-encode (paper §3.4): which policy flies the boat each tick, and what it sees.

A small state machine with no I/O, laid out as a helm: mission progress first, then
behaviours that each bid for the helm in priority order, then one hard constraint over
whichever bid won.

=====================  ===================================================================
part                   what it decides
=====================  ===================================================================
``progress``           θ_total of the buoy being circled (eq. 11), when a buoy is done,
                       the mirrored circle world for a requested sense, the re-approach
                       point after a lap off the band, the departure round an inspected
                       buoy, home reached
``detection``          the target buoy masked out of the scan; when avoidance starts
                       (a confirmed, approaching return) and ends (radar clear)
``behaviours``         avoidance > departure > re-approach > orbit entry > orbit >
                       return home: the module and its inputs, encoded as in training
``keep_out``           no module may hold a course into a known buoy: full rudder away
``unit``               the tick, in that order, and its :class:`Decision`
=====================  ===================================================================

Phases: circle buoy 1 … circle buoy K → goal-directed navigation home → done.
"""

from runtime.decide.geometry import course_after_lag, lies_beyond, mask_known_buoy, orbit_entry_point, pass_geometry
from runtime.decide.keep_out import DEAD_AHEAD_M, KeepOut, keep_out_turn
from runtime.decide.plan import (CIRCLE, DONE, HOLD, HOME, BoatState, DecideConfig, Decision, KeepOutTurn, MissionPlan,
                                 RadarScan)
from runtime.decide.unit import DecideAndEncode

__all__ = ["BoatState", "CIRCLE", "DEAD_AHEAD_M", "DONE", "DecideAndEncode", "DecideConfig", "Decision", "HOLD",
           "HOME", "KeepOut", "KeepOutTurn", "MissionPlan", "RadarScan", "course_after_lag", "keep_out_turn",
           "lies_beyond", "mask_known_buoy", "orbit_entry_point", "pass_geometry"]
