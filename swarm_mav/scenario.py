"""Glue: a validated Mission -> the control core's objects (graph, law, observer, initial state).

`build_scenario(mission)` is what `check`, `simulate`, the coordinator and replay call. It raises
GraphError / StabilityError (unless ``check=False``) when the mission fails its certificate.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy.spatial.distance import pdist

from swarm_mav.control.assignment import assign_schedule
from swarm_mav.control.certificate import Certificate, certify, with_sampled_check
from swarm_mav.control.controller import ControlLaw, ControllerState
from swarm_mav.control.disturbance import disturbance_steady_state, equivalent_gains
from swarm_mav.control.formation import ConstantFormation, Formation, PiecewiseFormation, TanhFormation, shape_offsets
from swarm_mav.control.graph import Graph
from swarm_mav.control.observers import KalmanBank, equivalent_xi, kalman_steady_state, luenberger_discrete_gains
from swarm_mav.control.reference import (
    ConstantReference,
    PiecewiseReference,
    Reference,
    TanhPulseReference,
    ZeroReference,
)
from swarm_mav.control.safety_filter import FilterParams
from swarm_mav.control.separation import (
    SeparatedSpectrum,
    disturbance_input_gain,
    separated_spectrum,
    with_separated_check,
)
from swarm_mav.errors import GraphError, MissionError
from swarm_mav.mission import FormationSpec, GraphSpec, Mission, ReferenceSpec, ShapeSpec

__all__ = ["Scenario", "build_scenario", "build_graph", "build_formation", "build_reference"]


@dataclass(frozen=True, eq=False)
class Scenario:
    """The mission turned into core objects. Shapes: N vehicles, n = mission.dimension.

    law : ControlLaw; observer : 'kalman' | 'luenberger' | 'none';
    xi1, xi2 : (N,) Luenberger gains (for Kalman: the steady-state filter's equivalent at dt_s);
    p0, v0 : (N, n) true initial state; p_hat0, v_hat0 : (N, n) initial estimates;
    dt_s : control period 1 / control_rate_hz.
    """

    mission: Mission
    law: ControlLaw
    observer: str
    xi1: np.ndarray
    xi2: np.ndarray
    p0: np.ndarray
    v0: np.ndarray
    p_hat0: np.ndarray
    v_hat0: np.ndarray
    dt_s: float
    assignment: np.ndarray | None = None  # (M, N): slot of each vehicle in each formation key

    def filter_params(self) -> FilterParams | None:
        """The safety filter's parameters from the mission (None with safety.filter: off)."""
        m = self.mission
        f, sp = m.safety.filter, m.setpoint
        if f.type == "off":
            return None
        accel = sp.mode == "acceleration"
        return FilterParams(sp.mode, m.safety.min_separation_m, sp.max_accel_mps2 if accel else sp.max_speed_mps,
                            f.braking_fraction * sp.max_accel_mps2, gamma=f.gamma, margin_m=f.margin_m,
                            geofence_radius_m=m.safety.geofence_radius_m, max_altitude_m=m.safety.max_altitude_m,
                            lag_s=f.lag_s, dt_s=self.dt_s,
                            solver=f.solver, deadlock_s=f.deadlock_s, deadlock_angle_deg=f.deadlock_angle_deg,
                            right_hand_deg=f.right_hand_deg, split=f.split if f.split != "auto" else
                            "half" if accel else "nominal")

    @property
    def graph(self) -> Graph:
        return self.law.graph

    @property
    def n_vehicles(self) -> int:
        return self.law.n_vehicles

    @property
    def dimension(self) -> int:
        return self.law.dimension

    @property
    def duration_s(self) -> float:
        return self.mission.duration_s

    @cached_property
    def vehicle_model(self):  # noqa: ANN201 - a sitl_mock VehicleModel, or None (the ideal mock)
        """The mission's vehicles.model, loaded (None without one)."""
        spec = getattr(self.mission.vehicles, "model", None)
        if spec is None:
            return None
        from sitl_mock.vehicle_model import load_model

        return load_model(spec)

    @property
    def autopilot_jerk_mps3(self) -> float:
        """The vehicles' jerk limit if the mission names a model (0: none known)."""
        model = self.vehicle_model
        return 0.0 if model is None else float(model.max_jerk_mps3)

    def initial_controller_state(self) -> ControllerState:
        return ControllerState.zeros(self.n_vehicles, self.dimension)

    @property
    def initial_formation_error_m(self) -> float:
        e = self.p0 - self.law.formation.delta(0.0)
        return float(pdist(e).max())

    @cached_property
    def certificate(self) -> Certificate:
        # with the disturbance state the loop separates (control/separation.py): the law's own
        # certificate with the true velocity, and the sampled spectrum with the filter's error
        disturbance = self.mission.observer.disturbance
        observing = self.observer != "none" and not disturbance
        cert = certify(self.graph, self.law.k, self.law.gamma, self.law.c,
                       xi1=self.xi1 if observing else None, xi2=self.xi2 if observing else None,
                       pins=self.law.pins, mu=self.law.mu,
                       initial_error_m=self.initial_formation_error_m,
                       duration_s=self.mission.duration_s)
        if not cert.ok:
            return cert
        if disturbance:
            return with_separated_check(cert, self.disturbance_spectrum)
        return with_sampled_check(cert, self.law, self.dt_s, *self.discrete_observer_gains())

    @cached_property
    def disturbance_spectrum(self) -> SeparatedSpectrum:
        """The sampled loop's spectrum with the disturbance state (controller ∪ filter error)."""
        o = self.mission.observer
        return separated_spectrum(self.law, self.dt_s, self.mission.setpoint.mode, o.accel_noise_std_mps2,
                                  o.position_noise_std_m, o.disturbance_walk_std)

    def disturbance_gains(self) -> np.ndarray | None:
        """(3, N) continuous-equivalent gains (xi1, xi2, xi3) of the disturbance filter, or None without it."""
        o = self.mission.observer
        if not o.disturbance:
            return None
        b = disturbance_input_gain(self.mission.setpoint.mode, self.law.gamma)
        out = np.zeros((3, self.n_vehicles))
        for i, bi in enumerate(b):
            K, _ = disturbance_steady_state(self.dt_s, float(bi), o.accel_noise_std_mps2, o.position_noise_std_m,
                                            o.disturbance_walk_std)
            out[:, i] = equivalent_gains(K, self.dt_s, float(bi))
        return out

    def discrete_observer_gains(self) -> tuple[np.ndarray, np.ndarray] | tuple[None, None]:
        """(g1, g2) : (N,) of the sampled observer at dt_s: the pole-matched Luenberger gains, or the
        steady-state Kalman gain (the bank converges to it); (None, None) without an observer."""
        if self.observer == "none":
            return None, None
        if self.observer == "kalman":
            o = self.mission.observer
            K, _ = kalman_steady_state(self.dt_s, o.accel_noise_std_mps2, o.position_noise_std_m)
            return np.full(self.n_vehicles, K[0]), np.full(self.n_vehicles, K[1])
        return luenberger_discrete_gains(self.xi1, self.xi2, self.dt_s)

    def kalman_bank(self, backend: str = "batched", t0_s: float = 0.0) -> KalmanBank:
        o = self.mission.observer
        return KalmanBank(self.p_hat0, self.v_hat0, accel_noise_std_mps2=o.accel_noise_std_mps2,
                          position_noise_std_m=o.position_noise_std_m,
                          initial_position_std_m=o.initial_position_std_m,
                          initial_velocity_std_mps=o.initial_velocity_std_mps,
                          t0_s=t0_s, backend=backend)  # type: ignore[arg-type]


def build_graph(spec: GraphSpec, n_vehicles: int, positions: np.ndarray) -> Graph:
    top = spec.topology
    if top == "directed-ring":
        return Graph.directed_ring(n_vehicles)
    if top == "ring":
        return Graph.ring(n_vehicles)
    if top == "complete":
        return Graph.complete(n_vehicles)
    if top == "circulant":
        return Graph.circulant(n_vehicles, spec.offsets or ())
    if top == "k-nearest":
        return Graph.k_nearest(positions, int(spec.k or 0), spec.symmetric)
    if top == "edges":
        return Graph.from_edges(n_vehicles, spec.edges or ())
    raise GraphError(f"unknown topology {top!r}")


def _shape(shape: ShapeSpec, n_vehicles: int, dim: int, where: str, path: str | None) -> np.ndarray:
    try:
        return shape_offsets(shape.kind, n_vehicles, dim, **dict(shape.params))
    except (ValueError, KeyError) as exc:
        raise MissionError(f"cannot build shape {shape.kind!r}: {exc}", path=path, field=where) from None


def _keys(spec: FormationSpec, n_vehicles: int, dim: int, path: str | None) -> list[tuple[np.ndarray, bool]]:
    """Each key's slots in the file's order, and whether it was given by shape."""
    if spec.type == "constant":
        if spec.offsets is not None:
            return [(spec.offsets, False)]
        return [(_shape(spec.shape, n_vehicles, dim, "formation.shape", path), True)]  # type: ignore[arg-type]
    return [(key.offsets, False) if key.offsets is not None else
            (_shape(key.shape, n_vehicles, dim, f"formation.shapes[{i}].shape", path), True)  # type: ignore[arg-type]
            for i, key in enumerate(spec.keys)]


def build_formation(spec: FormationSpec, n_vehicles: int, dim: int, path: str | None = None,
                    start: np.ndarray | None = None) -> tuple[Formation, np.ndarray | None]:
    """The formation schedule and its assignment ((M, N) slot per vehicle per key, or None when
    every key keeps the file's order). Keys given by shape are assigned (formation.assign, default
    auto) from `start` (the mission's initial positions) and then from key to key; explicit
    offsets keep the user's order unless formation.assign says otherwise."""
    if spec.type == "tanh":
        return TanhFormation(spec.delta0, spec.delta1, spec.a, spec.b), None  # type: ignore[arg-type]
    if spec.type not in ("constant", "piecewise"):
        raise MissionError(f"unknown formation type {spec.type!r}", path=path, field="formation.type")
    keys = _keys(spec, n_vehicles, dim, path)
    methods = tuple(spec.assign or ("auto" if by_shape else "none") for _, by_shape in keys)
    shapes = np.stack([k for k, _ in keys])
    perms = None
    if any(mth != "none" for mth in methods):
        p0 = np.zeros((n_vehicles, dim)) if start is None else np.asarray(start, dtype=float)
        perms = assign_schedule(p0, shapes, methods)
        shapes = np.stack([shapes[m][perms[m]] for m in range(len(shapes))])
    if spec.type == "constant":
        return ConstantFormation(shapes[0]), perms
    return PiecewiseFormation(shapes, np.array([key.at_s for key in spec.keys]), spec.blend_s), perms


def build_reference(spec: ReferenceSpec, dim: int) -> Reference:
    if spec.type == "zero":
        return ZeroReference(dim)
    if spec.type == "constant":
        return ConstantReference(spec.velocity)  # type: ignore[arg-type]
    if spec.type == "tanh-pulse":
        return TanhPulseReference(spec.base, spec.amplitude, spec.t_on_s, spec.t_off_s, spec.rate)  # type: ignore[arg-type]
    if spec.type == "piecewise":
        return PiecewiseReference(np.stack([s.velocity for s in spec.segments]),
                                  np.array([s.at_s for s in spec.segments]), spec.blend_s)
    raise MissionError(f"unknown reference type {spec.type!r}", field="reference.type")


def build_scenario(mission: Mission, *, check: bool = True) -> Scenario:
    """Build the core objects. With ``check`` (default) raise GraphError / StabilityError when the
    certificate fails (the graph misses its proposition's requirement, or the loop is not Hurwitz)."""
    N, n = mission.n_vehicles, mission.dimension
    p0 = np.array(mission.vehicles.initial_positions, dtype=float)
    v0 = np.array(mission.vehicles.initial_velocities, dtype=float)
    graph = build_graph(mission.graph, N, p0)
    formation, assignment = build_formation(mission.formation, N, n, mission.path, start=p0)
    reference = build_reference(mission.reference, n)
    ctl = mission.controller
    law = ControlLaw(graph, ctl.k, ctl.gamma, ctl.c, formation, reference,
                     pins=mission.reference.pins, mu=ctl.mu)
    obs = mission.observer
    dt_s = 1.0 / mission.control_rate_hz
    if obs.type == "kalman":
        K, _ = kalman_steady_state(dt_s, obs.accel_noise_std_mps2, obs.position_noise_std_m)
        x1, x2 = equivalent_xi(K, dt_s)
        xi1, xi2 = np.full(N, x1), np.full(N, x2)
    else:
        xi1, xi2 = np.array(obs.xi1, dtype=float), np.array(obs.xi2, dtype=float)
    if obs.type == "none":
        p_hat0, v_hat0 = p0.copy(), v0.copy()
    elif obs.initial == "zero":
        p_hat0, v_hat0 = np.zeros((N, n)), np.zeros((N, n))
    else:
        p_hat0, v_hat0 = p0.copy(), np.zeros((N, n))
    scenario = Scenario(mission, law, obs.type, xi1, xi2, p0, v0, p_hat0, v_hat0, dt_s, assignment)
    if check:
        scenario.certificate.raise_for_problems()
    return scenario
