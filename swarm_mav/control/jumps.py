"""Position jumps in the telemetry, and the observer reset that keeps them from becoming velocity.

An autopilot's estimator sometimes moves its position at once: a new EKF origin, a GPS glitch
recovered, a lane switch, ArduPilot's land detector on a quadplane. The vehicle did not move like
that, but an observer fed through such a step sees a velocity of the step divided by one sample
interval, and the controller acts on it. A jump here is an innovation (sample minus prediction) of
at least `JUMP_MIN_M` that would need more than `JUMP_SPEED_MPS`; that is faster than the vehicles
this tool flies (ArduCopter's WPNAV_SPEED tops out at 20 m/s; small fixed wings cruise at 15-30 m/s).
At a jump the observer takes the new position as it is and keeps its velocity and velocity
uncertainty, and the position uncertainty restarts at the sensor's. Pure numpy, no clocks.
"""

from __future__ import annotations

import numpy as np

__all__ = ["JUMP_MIN_M", "JUMP_SPEED_MPS", "jumped", "reset_positions"]

JUMP_MIN_M = 5.0
JUMP_SPEED_MPS = 50.0


def jumped(p_hat: np.ndarray, v_hat: np.ndarray, z: np.ndarray, dt: np.ndarray, u: np.ndarray,
           mask: np.ndarray) -> np.ndarray:
    """(N,) bool: rows in mask whose sample z is a jump from the observer's prediction over dt.
    p_hat, v_hat, z, u : (N, n); dt : (N,) (rows outside mask are ignored)."""
    d = np.where(mask, np.maximum(dt, 0.0), 0.0)[:, None]
    innovation = np.linalg.norm(z - (p_hat + d * v_hat + 0.5 * d * d * u), axis=1)
    limit = np.maximum(JUMP_MIN_M, JUMP_SPEED_MPS * d[:, 0])
    return mask & np.isfinite(innovation) & (innovation >= limit)


def reset_positions(p_hat: np.ndarray, P: np.ndarray | None, z: np.ndarray, rows: np.ndarray,
                    r_var: float) -> tuple[np.ndarray, np.ndarray | None]:
    """Copies of p_hat (N, n) and the Kalman covariance P (N, n, 2, 2) or None, with the rows in
    `rows` moved to z: position variance r_var, no position-velocity correlation, velocity kept."""
    p = p_hat.copy()
    p[rows] = z[rows]
    if P is None:
        return p, None
    P2 = P.copy()
    P2[rows, :, 0, 0] = r_var
    P2[rows, :, 0, 1] = P2[rows, :, 1, 0] = 0.0
    return p, P2
