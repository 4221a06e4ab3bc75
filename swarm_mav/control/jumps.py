"""Position jumps in the telemetry, and the observer reset that keeps them from becoming velocity.

An autopilot's estimator sometimes moves its position at once: a new EKF origin, a GPS glitch
recovered, a lane switch, ArduPilot's land detector on a quadplane. The vehicle did not move like
that, but an observer fed through such a step sees a velocity of the step divided by one sample
interval, and the controller acts on it. A jump here is an innovation (sample minus prediction) of
at least `JUMP_MIN_M` that would need more than `JUMP_SPEED_MPS`; that is faster than the vehicles
this tool flies (ArduCopter's WPNAV_SPEED tops out at 20 m/s; small fixed wings cruise at 15-30 m/s).
A jump must also be sudden: at least `JUMP_SUDDEN` times the vehicle's previous innovation, so an
observer still converging from a wrong start (the paper's p_hat(0) = 0) is left to converge.
At a jump the observer takes the new position as it is and keeps its velocity and velocity
uncertainty, and the position uncertainty restarts at the sensor's. Pure numpy, no clocks.
"""

from __future__ import annotations

import numpy as np

from swarm_mav.control.norms import row_norms

__all__ = ["JUMP_MIN_M", "JUMP_SPEED_MPS", "JUMP_SUDDEN", "innovations", "jumped", "predicted", "reset_positions"]

JUMP_MIN_M = 5.0
JUMP_SPEED_MPS = 50.0
JUMP_SUDDEN = 10.0


def innovations(p_hat: np.ndarray, v_hat: np.ndarray, z: np.ndarray, dt: np.ndarray, u: np.ndarray) -> np.ndarray:
    """(N,) |z - prediction over dt|. p_hat, v_hat, z, u : (N, n); dt : (N,)."""
    return row_norms(z - predicted(p_hat, v_hat, dt, u))


def predicted(p_hat: np.ndarray, v_hat: np.ndarray, dt: np.ndarray, u: np.ndarray) -> np.ndarray:
    """(N, n) where the observer predicts each vehicle over dt (N,) (0 for a negative dt), u held:
    what `innovations` measures a sample against."""
    d = np.maximum(dt, 0.0)[:, None]
    return p_hat + d * v_hat + 0.5 * d * d * u


def jumped(p_hat: np.ndarray, v_hat: np.ndarray, z: np.ndarray, dt: np.ndarray, u: np.ndarray,
           mask: np.ndarray, previous: np.ndarray | None = None, *,
           innovation: np.ndarray | None = None) -> np.ndarray:
    """(N,) bool: rows in mask whose sample z is a jump from the observer's prediction over dt.
    previous : (N,) each row's innovation at its last sample (inf: unknown), for the sudden test;
    innovation : `innovations(p_hat, v_hat, z, where(mask, dt, 0), u)` if the caller has it."""
    if innovation is None:
        innovation = innovations(p_hat, v_hat, z, np.where(mask, dt, 0.0), u)
    if len(innovation) and np.maximum.reduce(innovation) < JUMP_MIN_M:
        # every innovation below the smallest limit (the usual tick; a NaN makes this False): no jump
        return np.zeros(len(innovation), dtype=bool)
    limit = np.maximum(JUMP_MIN_M, JUMP_SPEED_MPS * np.where(mask, np.maximum(dt, 0.0), 0.0))
    out = mask & np.isfinite(innovation) & (innovation >= limit)
    if previous is not None:
        out &= innovation >= JUMP_SUDDEN * previous
    return out


def reset_positions(p_hat: np.ndarray, P: np.ndarray | None, z: np.ndarray, rows: np.ndarray,
                    r_var: float, v_hat: np.ndarray | None = None, dt: np.ndarray | None = None,
                    u: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray | None]:
    """Copies of p_hat (N, n) and the Kalman covariance P (N, n, 2, 2) or None, with the rows in
    `rows` moved to z: position variance r_var, no position-velocity correlation, velocity kept.
    With v_hat, dt and u, the rows are moved to where a prediction over dt lands on z instead (so
    that the next observer step, which predicts first, sees no innovation)."""
    p = p_hat.copy()
    p[rows] = z[rows]
    if v_hat is not None and dt is not None and u is not None:
        d = np.maximum(dt[rows], 0.0)[:, None]
        p[rows] -= d * v_hat[rows] + 0.5 * d * d * u[rows]
    if P is None:
        return p, None
    P2 = P.copy()
    P2[rows, :, 0, 0] = r_var
    P2[rows, :, 0, 1:] = 0.0  # (with the disturbance state, P is (N, n, 3, 3): d is kept too)
    P2[rows, :, 1:, 0] = 0.0
    return p, P2
