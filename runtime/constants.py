"""Environment and encoding constants of the paper's Table 1, in SI units.

These are shared by training (the environments) and by the runtime (detection,
masking, encoding, termination of each phase), so a policy is deployed against the
same thresholds it was trained with.
"""

from __future__ import annotations

import math

GOAL_TOLERANCE_M = 0.5
"""E_g: goal reached when the distance to the goal is below this (§3.2.1)."""

ORBIT_RADIUS_M = 5.0
"""R_r: expected circumnavigation radius used in training (§3.2.1)."""

ORBIT_TOLERANCE_M = 0.5
"""D_t: |d_e| above this resets the accumulated circumnavigation angle (§3.2.1, eq. 11)."""

ORBIT_ANGLE_TOLERANCE_RAD = 0.01
"""E_c: the orbit is complete when |θ_total| ≥ 2π − E_c (§3.2.1)."""

ORBIT_COMPLETE_RAD = 2.0 * math.pi - ORBIT_ANGLE_TOLERANCE_RAD

BUOY_RADIUS_M = 0.8
"""R_buoy: a boat closer than this to the buoy centre has collided (§3.2.1)."""

OBSTACLE_RADIUS_M = 0.75
"""R_obstacle: nominal radius of an obstacle vessel modelled as a circle (§3.3.1)."""

RADAR_BEAMS = 360
"""N_scan: beams over 360°, beam 0 along the bow, counter-clockwise (§3.3.1)."""

RADAR_RANGE_M = 10.0
"""R_radar: maximum detection range; a beam with no return reads this (§3.3.1)."""

SAFETY_RADIUS_M = 1.0
"""R_usv: own-ship safety radius; any beam below it is a collision (§3.3.1)."""

RADAR_DECAY = 0.8
"""γ_ri: per-frame decay of the radar history image (§3.3.3, eq. 24). Table 1 prints
a unit (m) next to it; it is a dimensionless ratio."""

RADAR_IMAGE_SIZE_PX = 256
"""Side of the encoded radar image (§3.3.3)."""

STEERING_LAG_S = 0.8
"""The steering lag the runtime assumes for the boat it steers unless told otherwise: the
yaw time constant (Nomoto T) of the training hull. The keep-out checks the course as it
will be after this lag (:class:`runtime.control.ControlConfig`)."""

TRAINED_RUDDER_GAIN_PER_M = (0.2, 0.8)
"""Nomoto K of the randomised hulls the policies are trained on, /(m·rad) (low, high)."""

TRAINED_YAW_TIME_CONSTANT_S = (0.0, 1.5)
"""Nomoto T of those hulls, s (low, high)."""
