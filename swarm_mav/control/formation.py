"""Formation offsets delta(t), delta_dot(t), delta_ddot(t), each an (N, n) ndarray (docs/theory.md §3).

Every formation is C2 in time so the controller's theta_dot = ... + delta_ddot is defined.
Shapes are in the mission frame (local NED: axis 0 north, axis 1 east, axis 2 down); angles are
measured from north towards east. All shape helpers return offsets with mean zero.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from swarm_mav.control.blend import blend, check_keys, smoothstep5

__all__ = [
    "Formation",
    "ConstantFormation",
    "TanhFormation",
    "PiecewiseFormation",
    "smoothstep5",
    "shape_offsets",
    "SHAPE_KINDS",
]


@runtime_checkable
class Formation(Protocol):
    @property
    def n_vehicles(self) -> int: ...
    @property
    def dimension(self) -> int: ...

    def delta(self, t: float) -> np.ndarray: ...
    def delta_dot(self, t: float) -> np.ndarray: ...
    def delta_ddot(self, t: float) -> np.ndarray: ...
    def select(self, keep: np.ndarray) -> Formation: ...


def _frozen(a: np.ndarray | Sequence[Sequence[float]]) -> np.ndarray:
    out = np.array(a, dtype=float)
    if out.ndim != 2:
        raise ValueError(f"offsets must be an (N, n) array, got shape {out.shape}")
    out.setflags(write=False)
    return out


@dataclass(frozen=True, eq=False)
class ConstantFormation:
    """delta(t) = offsets. offsets : (N, n)."""

    offsets: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "offsets", _frozen(self.offsets))

    @property
    def n_vehicles(self) -> int:
        return int(self.offsets.shape[0])

    @property
    def dimension(self) -> int:
        return int(self.offsets.shape[1])

    def delta(self, t: float) -> np.ndarray:
        return self.offsets.copy()

    def delta_dot(self, t: float) -> np.ndarray:
        return np.zeros_like(self.offsets)

    def delta_ddot(self, t: float) -> np.ndarray:
        return np.zeros_like(self.offsets)

    def select(self, keep: np.ndarray) -> ConstantFormation:
        return ConstantFormation(self.offsets[np.asarray(keep)])


@dataclass(frozen=True, eq=False)
class TanhFormation:
    """The paper's morph: delta(t) = delta0 + delta1 * tanh(a t - b). delta0, delta1 : (N, n)."""

    delta0: np.ndarray
    delta1: np.ndarray
    a: float
    b: float

    def __post_init__(self) -> None:
        d0, d1 = _frozen(self.delta0), _frozen(self.delta1)
        if d0.shape != d1.shape:
            raise ValueError(f"delta0 {d0.shape} and delta1 {d1.shape} differ in shape")
        object.__setattr__(self, "delta0", d0)
        object.__setattr__(self, "delta1", d1)

    @property
    def n_vehicles(self) -> int:
        return int(self.delta0.shape[0])

    @property
    def dimension(self) -> int:
        return int(self.delta0.shape[1])

    def delta(self, t: float) -> np.ndarray:
        return self.delta0 + self.delta1 * math.tanh(self.a * t - self.b)

    def delta_dot(self, t: float) -> np.ndarray:
        th = math.tanh(self.a * t - self.b)
        return self.delta1 * (self.a * (1.0 - th * th))  # d/dt tanh = a sech^2

    def delta_ddot(self, t: float) -> np.ndarray:
        th = math.tanh(self.a * t - self.b)
        return self.delta1 * (-2.0 * self.a * self.a * th * (1.0 - th * th))

    def select(self, keep: np.ndarray) -> TanhFormation:
        k = np.asarray(keep)
        return TanhFormation(self.delta0[k], self.delta1[k], self.a, self.b)


@dataclass(frozen=True, eq=False)
class PiecewiseFormation:
    """Hold each shape, blending into shape m over [at_s[m], at_s[m] + blend_s] with `smoothstep5`.

    delta(t) = shapes[0] + sum_m s((t - at_s[m]) / blend_s) (shapes[m] - shapes[m-1]), m >= 1,
    which is C2 even if blends overlap. shapes : (M, N, n); at_s : (M,) increasing (at_s[0] unused).
    """

    shapes: np.ndarray
    at_s: np.ndarray
    blend_s: float

    def __post_init__(self) -> None:
        shapes, at = check_keys(self.shapes, self.at_s, self.blend_s, "shapes")
        if shapes.ndim != 3:
            raise ValueError(f"shapes must be (M, N, n), got {shapes.shape}")
        object.__setattr__(self, "shapes", shapes)
        object.__setattr__(self, "at_s", at)

    @property
    def n_vehicles(self) -> int:
        return int(self.shapes.shape[1])

    @property
    def dimension(self) -> int:
        return int(self.shapes.shape[2])

    def _derivative(self, t: float, order: int) -> np.ndarray:
        return blend(self.shapes, self.at_s, self.blend_s, t, order)

    def delta(self, t: float) -> np.ndarray:
        return self._derivative(t, 0)

    def delta_dot(self, t: float) -> np.ndarray:
        return self._derivative(t, 1)

    def delta_ddot(self, t: float) -> np.ndarray:
        return self._derivative(t, 2)

    def select(self, keep: np.ndarray) -> PiecewiseFormation:
        return PiecewiseFormation(self.shapes[:, np.asarray(keep)], self.at_s, self.blend_s)


# ---------------------------------------------------------------------------------- shapes

SHAPE_KINDS = ("polygon", "line", "grid", "v", "sphere")


def shape_offsets(kind: str, n_vehicles: int, dimension: int = 2, **params: float) -> np.ndarray:
    """Offsets (N, dimension) of a named shape, centred on the origin (mean zero).

    kind and params (metres, degrees; angles from north towards east):
      polygon: radius_m, rotation_deg=0     vehicle i at angle rotation + 360 i / N
      line:    spacing_m, heading_deg=90    along the heading (90: east), vehicle 0 first
      grid:    spacing_m, columns=ceil(sqrt N)   rows along north, columns along east
      v:       spacing_m, angle_deg=90      apex (vehicle 0) leads north; arms alternate right/left,
                                            angle_deg is the full opening angle
      sphere:  radius_m                     3D only, Fibonacci lattice
    In 3D a 2D kind takes z_step_m=0: alternate vehicles at +-z_step_m/2 (then re-centred).
    """
    n = int(n_vehicles)
    if n < 1:
        raise ValueError(f"n_vehicles must be >= 1, got {n}")
    if dimension not in (2, 3):
        raise ValueError(f"dimension must be 2 or 3, got {dimension}")
    p = dict(params)
    z_step = float(p.pop("z_step_m", 0.0))
    if kind == "sphere":
        if dimension != 3:
            raise ValueError("the sphere shape needs dimension 3")
        radius = float(p.pop("radius_m"))
        _no_extra(kind, p)
        i = np.arange(n) + 0.5
        z = 1.0 - 2.0 * i / n
        r = np.sqrt(1.0 - z * z)
        phi = math.pi * (3.0 - math.sqrt(5.0)) * i  # golden angle
        pts = radius * np.column_stack([r * np.cos(phi), r * np.sin(phi), z])
        return pts - pts.mean(axis=0)
    if kind == "polygon":
        radius = float(p.pop("radius_m"))
        rot = math.radians(float(p.pop("rotation_deg", 0.0)))
        ang = rot + 2.0 * math.pi * np.arange(n) / n
        xy = radius * np.column_stack([np.cos(ang), np.sin(ang)])
    elif kind == "line":
        spacing = float(p.pop("spacing_m"))
        heading = math.radians(float(p.pop("heading_deg", 90.0)))
        s = spacing * (np.arange(n) - (n - 1) / 2.0)
        xy = np.column_stack([s * math.cos(heading), s * math.sin(heading)])
    elif kind == "grid":
        spacing = float(p.pop("spacing_m"))
        cols_raw = p.pop("columns", None)
        cols = int(math.ceil(math.sqrt(n))) if cols_raw is None else int(cols_raw)
        if cols < 1:
            raise ValueError(f"grid columns must be >= 1, got {cols}")
        idx = np.arange(n)
        xy = spacing * np.column_stack([-(idx // cols), idx % cols]).astype(float)
    elif kind == "v":
        spacing = float(p.pop("spacing_m"))
        half = math.radians(float(p.pop("angle_deg", 90.0))) / 2.0
        idx = np.arange(n)
        rank = (idx + 1) // 2  # 0, 1, 1, 2, 2, ...
        side = np.where(idx % 2 == 1, 1.0, -1.0)  # odd vehicles on the east (right) arm
        xy = spacing * np.column_stack([-rank * math.cos(half), side * rank * math.sin(half)])
    else:
        raise ValueError(f"unknown shape kind {kind!r}; allowed: {', '.join(SHAPE_KINDS)}")
    _no_extra(kind, p)
    if dimension == 3:
        z = np.where(np.arange(n) % 2 == 0, 0.5, -0.5) * z_step
        pts = np.column_stack([xy, z])
    else:
        if z_step:
            raise ValueError("z_step_m needs dimension 3")
        pts = xy
    return pts - pts.mean(axis=0)


def _no_extra(kind: str, p: dict[str, float]) -> None:
    if p:
        raise ValueError(f"shape {kind!r} does not take {', '.join(sorted(p))}")
