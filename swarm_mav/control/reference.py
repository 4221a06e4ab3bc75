"""Reference (flocking) velocity profiles v_d(t), v_d_dot(t), each an (n,) ndarray (docs/theory.md §3, §7).

`displacement(t)` = integral of v_d from 0 to t, i.e. p_d(t) of docs/theory.md §3: where the group's
centroid should be relative to its start (used by metrics and tests).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from swarm_mav.control.blend import blend, blend_integral, check_keys

__all__ = [
    "Reference",
    "ZeroReference",
    "ConstantReference",
    "TanhPulseReference",
    "PiecewiseReference",
]


@runtime_checkable
class Reference(Protocol):
    @property
    def dimension(self) -> int: ...

    def v_d(self, t: float) -> np.ndarray: ...
    def v_d_dot(self, t: float) -> np.ndarray: ...
    def displacement(self, t: float) -> np.ndarray: ...


def _vec(v: object) -> np.ndarray:
    out = np.array(v, dtype=float)
    if out.ndim != 1:
        raise ValueError(f"a velocity must be an (n,) vector, got shape {out.shape}")
    out.setflags(write=False)
    return out


@dataclass(frozen=True)
class ZeroReference:
    """v_d = 0: pure (time-varying) formation control."""

    dimension: int

    def v_d(self, t: float) -> np.ndarray:
        return np.zeros(self.dimension)

    def v_d_dot(self, t: float) -> np.ndarray:
        return np.zeros(self.dimension)

    def displacement(self, t: float) -> np.ndarray:
        return np.zeros(self.dimension)


@dataclass(frozen=True, eq=False)
class ConstantReference:
    velocity: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "velocity", _vec(self.velocity))

    @property
    def dimension(self) -> int:
        return int(self.velocity.shape[0])

    def v_d(self, t: float) -> np.ndarray:
        return self.velocity.copy()

    def v_d_dot(self, t: float) -> np.ndarray:
        return np.zeros(self.dimension)

    def displacement(self, t: float) -> np.ndarray:
        return self.velocity * t


def _log_cosh(x: float) -> float:
    # log cosh x = |x| + log1p(exp(-2|x|)) - log 2, without overflow
    ax = abs(x)
    return ax + math.log1p(math.exp(-2.0 * ax)) - math.log(2.0)


@dataclass(frozen=True, eq=False)
class TanhPulseReference:
    """v_d = base + amplitude P(t), P(t) = tanh(rate (t - t_on_s)) - tanh(rate (t - t_off_s)).

    The paper's §6.2 run: base (0.6, 0), amplitude (-0.1, 0.2), t_on 10, t_off 30, rate 1.
    """

    base: np.ndarray
    amplitude: np.ndarray
    t_on_s: float
    t_off_s: float
    rate: float = 1.0

    def __post_init__(self) -> None:
        b, a = _vec(self.base), _vec(self.amplitude)
        if b.shape != a.shape:
            raise ValueError(f"base {b.shape} and amplitude {a.shape} differ in shape")
        object.__setattr__(self, "base", b)
        object.__setattr__(self, "amplitude", a)

    @property
    def dimension(self) -> int:
        return int(self.base.shape[0])

    def pulse(self, t: float) -> float:
        return math.tanh(self.rate * (t - self.t_on_s)) - math.tanh(self.rate * (t - self.t_off_s))

    def v_d(self, t: float) -> np.ndarray:
        return self.base + self.amplitude * self.pulse(t)

    def v_d_dot(self, t: float) -> np.ndarray:
        t1 = math.tanh(self.rate * (t - self.t_on_s))
        t2 = math.tanh(self.rate * (t - self.t_off_s))
        return self.amplitude * (self.rate * ((1.0 - t1 * t1) - (1.0 - t2 * t2)))

    def displacement(self, t: float) -> np.ndarray:
        r = self.rate
        integral_p = (_log_cosh(r * (t - self.t_on_s)) - _log_cosh(-r * self.t_on_s)
                      - _log_cosh(r * (t - self.t_off_s)) + _log_cosh(-r * self.t_off_s)) / r
        return self.base * t + self.amplitude * integral_p


@dataclass(frozen=True, eq=False)
class PiecewiseReference:
    """Hold each velocity, blending into velocity m over [at_s[m], at_s[m] + blend_s] (C2 quintic).

    velocities : (M, n); at_s : (M,) increasing (at_s[0] unused: the first velocity holds from t = 0).
    """

    velocities: np.ndarray
    at_s: np.ndarray
    blend_s: float

    def __post_init__(self) -> None:
        vel, at = check_keys(self.velocities, self.at_s, self.blend_s, "velocities")
        if vel.ndim != 2:
            raise ValueError(f"velocities must be (M, n), got {vel.shape}")
        object.__setattr__(self, "velocities", vel)
        object.__setattr__(self, "at_s", at)

    @property
    def dimension(self) -> int:
        return int(self.velocities.shape[1])

    def v_d(self, t: float) -> np.ndarray:
        return blend(self.velocities, self.at_s, self.blend_s, t, 0)

    def v_d_dot(self, t: float) -> np.ndarray:
        return blend(self.velocities, self.at_s, self.blend_s, t, 1)

    def displacement(self, t: float) -> np.ndarray:
        return blend_integral(self.velocities, self.at_s, self.blend_s, t)
