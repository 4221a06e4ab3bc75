"""The C2 quintic blend between held keys, shared by piecewise formations and reference velocities.

    x(t) = keys[0] + sum_m s((t - at_s[m]) / blend_s) (keys[m] - keys[m-1]),  m >= 1

with s the quintic smoothstep. Its first and second derivatives vanish at both ends of every
blend, so x is C2 even where blends overlap. Pure numpy; keys may be (M, n) or (M, N, n).
"""

from __future__ import annotations

import numpy as np

__all__ = ["smoothstep5", "smoothstep5_integral", "check_keys", "blend", "blend_integral"]


def smoothstep5(tau: float) -> tuple[float, float, float]:
    """The quintic C2 blend s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5 on [0, 1], clamped outside.

    Returns (s, ds/dtau, d2s/dtau2); the first and second derivatives vanish at both ends.
    """
    if tau <= 0.0:
        return 0.0, 0.0, 0.0
    if tau >= 1.0:
        return 1.0, 0.0, 0.0
    t2 = tau * tau
    s = t2 * tau * (10.0 + tau * (-15.0 + 6.0 * tau))
    ds = 30.0 * t2 * (1.0 - tau) ** 2
    dds = 60.0 * tau * (1.0 - tau) * (1.0 - 2.0 * tau)
    return s, ds, dds


def smoothstep5_integral(t: float, blend_s: float) -> float:
    """Integral of s(u / blend_s) du from -inf to t (zero before the blend, linear after)."""
    if t <= 0.0:
        return 0.0
    if t >= blend_s:
        return blend_s / 2.0 + (t - blend_s)  # the integral of s over [0, 1] is 1/2
    tau = t / blend_s
    return blend_s * tau**4 * (2.5 - 3.0 * tau + tau * tau)  # 10/4 tau^4 - 15/5 tau^5 + 6/6 tau^6


def check_keys(keys: np.ndarray, at_s: np.ndarray, blend_s: float, what: str) -> tuple[np.ndarray, np.ndarray]:
    """Validated read-only copies of (keys, at_s). Raises ValueError."""
    k = np.array(keys, dtype=float)
    at = np.array(at_s, dtype=float)
    if k.ndim < 2 or k.shape[0] != at.shape[0] or k.shape[0] < 1:
        raise ValueError(f"{what} must have one row per key time, got {k.shape} for {at.shape}")
    if np.any(np.diff(at) <= 0):
        raise ValueError("at_s must increase")
    if not blend_s > 0:
        raise ValueError(f"blend_s must be > 0, got {blend_s}")
    k.setflags(write=False)
    at.setflags(write=False)
    return k, at


def blend(keys: np.ndarray, at_s: np.ndarray, blend_s: float, t: float, order: int) -> np.ndarray:
    """The order-th time derivative (0, 1 or 2) of the blended keys at time t."""
    out = keys[0].copy() if order == 0 else np.zeros(keys.shape[1:])
    scale = (1.0, 1.0 / blend_s, 1.0 / blend_s**2)[order]
    for m in range(1, keys.shape[0]):  # a loop over keys (few), never over vehicles
        w = smoothstep5((t - at_s[m]) / blend_s)[order] * scale
        if w != 0.0:
            out += w * (keys[m] - keys[m - 1])
    return out


def blend_integral(keys: np.ndarray, at_s: np.ndarray, blend_s: float, t: float) -> np.ndarray:
    """The integral of the blended keys from 0 to t."""
    out = keys[0] * t
    for m in range(1, keys.shape[0]):
        out = out + smoothstep5_integral(t - at_s[m], blend_s) * (keys[m] - keys[m - 1])
    return out
