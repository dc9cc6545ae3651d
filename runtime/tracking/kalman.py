"""Constant-velocity Kalman filter in the plane: state [x, y, vx, vy] (m, m/s), position measured.

Process noise is white acceleration of spectral density σ_a² per axis (the discretised
continuous model): Q = σ_a²·[[Δt⁴/4, Δt³/2], [Δt³/2, Δt²]] per axis. Pure functions on numpy
arrays; the tracker keeps the state.
"""

from __future__ import annotations

import numpy as np

H = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]])
"""Measurement matrix: the position."""


def transition(dt_s: float) -> np.ndarray:
    f = np.eye(4)
    f[0, 2] = f[1, 3] = dt_s
    return f


def process_noise(dt_s: float, accel_sigma_mps2: float) -> np.ndarray:
    q = accel_sigma_mps2 ** 2
    a, b, c = dt_s ** 4 / 4, dt_s ** 3 / 2, dt_s ** 2
    return q * np.array([[a, 0, b, 0], [0, a, 0, b], [b, 0, c, 0], [0, b, 0, c]])


def initial(position_xy, position_sigma_m: float, speed_sigma_mps: float) -> tuple[np.ndarray, np.ndarray]:
    """A new track at a measured position, velocity unknown (zero mean, ``speed_sigma_mps``)."""
    x = np.array([position_xy[0], position_xy[1], 0.0, 0.0], dtype=float)
    p = np.diag([position_sigma_m ** 2] * 2 + [speed_sigma_mps ** 2] * 2)
    return x, p


def predict(x: np.ndarray, p: np.ndarray, dt_s: float, accel_sigma_mps2: float) -> tuple[np.ndarray, np.ndarray]:
    f = transition(dt_s)
    return f @ x, f @ p @ f.T + process_noise(dt_s, accel_sigma_mps2)


def innovation(x: np.ndarray, p: np.ndarray, z_xy, position_sigma_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(ν, S): measurement residual and its covariance."""
    nu = np.asarray(z_xy, dtype=float) - H @ x
    return nu, H @ p @ H.T + np.eye(2) * position_sigma_m ** 2


def mahalanobis2(x: np.ndarray, p: np.ndarray, z_xy, position_sigma_m: float) -> float:
    """ν·S⁻¹·ν: chi-square with 2 degrees of freedom for a measurement of this track (S is
    2×2: inverted in closed form, this runs for every track–detection pair)."""
    r2 = position_sigma_m ** 2
    a, b, d = p[0, 0] + r2, p[0, 1], p[1, 1] + r2
    nx, ny = z_xy[0] - x[0], z_xy[1] - x[1]
    det = a * d - b * b
    return float((d * nx * nx - 2.0 * b * nx * ny + a * ny * ny) / det)


def update(x: np.ndarray, p: np.ndarray, z_xy, position_sigma_m: float) -> tuple[np.ndarray, np.ndarray]:
    nu, s = innovation(x, p, z_xy, position_sigma_m)
    k = p @ H.T @ np.linalg.inv(s)
    i_kh = np.eye(4) - k @ H
    # Joseph form: stays symmetric positive definite
    return x + k @ nu, i_kh @ p @ i_kh.T + k @ (np.eye(2) * position_sigma_m ** 2) @ k.T
