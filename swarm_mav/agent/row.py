"""Row i of the law: what vehicle i's agent computes from its own samples and its in-neighbours'.

The agent runs the central `FlightCore` itself, on full-fleet arrays, so that no line of the law
(observer, controller, altitude hold, saturation, the lost-vehicle rule) is copied:

- its own row carries its own sample, Kalman / Luenberger estimate, phi_i and vd_hat_i;
- each in-neighbour's row carries what that neighbour last published: p_j, phi_j, vd_hat_j;
- every other row is zero. Row i of ``L @ x`` sums a_ij x_j over the in-neighbours only (a_ik = 0
  elsewhere, and 0 * finite = 0 adds nothing), and every other step is elementwise per row, so
  row i comes out bit for bit what the central core computes when it is fed the same numbers.

A tick is split in two because vehicle i must publish phi_i(t_k) before its neighbours can use it:
``advance_to(t_k)`` integrates phi_i, vd_hat_i with the previous outputs (`controller.advance`),
then, with the neighbours' tick-k state in hand, ``command(...)`` evaluates the law for tick k.

Late neighbour data (age > 0) is extrapolated only where the mathematics knows the motion
(`swarm_mav.control.delay.extrapolate_neighbour`: the formation's and the reference's own motion,
exact once converged); phi_j and vd_hat_j are held. A zero age adds nothing, so lockstep runs
stay bit for bit.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace

import numpy as np

from swarm_mav.control.delay import extrapolate_neighbour
from swarm_mav.errors import MissionError
from swarm_mav.flight import Command, FlightCore, Samples
from swarm_mav.scenario import Scenario

__all__ = ["FILTER_MESSAGE", "GOVERNOR_MESSAGE", "NeighbourState", "RowCore"]

GOVERNOR_MESSAGE = ("the reference governor (anti_windup: governor, the default) re-plans the formation from the "
                    "whole fleet's state, which no single agent has: set setpoint.anti_windup: none to fly "
                    "decentralised")
FILTER_MESSAGE = ("the safety filter (safety.filter: cbf, the default) keeps apart every pair of vehicles within "
                  "reach, but an agent hears only its graph in-neighbours, so its share of the filter would miss "
                  "the others: set safety.filter: off to fly decentralised (the watch's separation hold stays)")


@dataclass(frozen=True, eq=False)
class NeighbourState:
    """What one in-neighbour published: sample time t_s, mission-frame p (3,), phi, vd_hat (n,)."""

    t_s: float
    p: np.ndarray
    phi: np.ndarray
    vd_hat: np.ndarray


class RowCore:
    """Vehicle `index` (0-based) of the scenario's fleet. z_ref_m : the altitude it holds (planar)."""

    def __init__(self, scenario: Scenario, index: int, *, z_ref_m: float) -> None:
        N = scenario.n_vehicles
        if not 0 <= index < N:
            raise ValueError(f"vehicle index {index} outside 0..{N - 1}")
        if scenario.mission.setpoint.anti_windup != "none":
            raise MissionError(GOVERNOR_MESSAGE, path=scenario.mission.path, field="setpoint.anti_windup")
        if scenario.mission.safety.filter.type != "off":
            raise MissionError(FILTER_MESSAGE, path=scenario.mission.path, field="safety.filter")
        z = np.zeros(N)
        z[index] = z_ref_m
        self.core = FlightCore(scenario, z_ref_m=z)
        self.index = index
        self.N = N
        self._index_graph()

    def _index_graph(self) -> None:
        """Where this vehicle and its in-neighbours sit in the (possibly reduced) core: computed
        when the graph changes, not every tick."""
        keep = self.core.keep
        self._active = bool(np.isin(self.index, keep))
        self._me = int(np.searchsorted(keep, self.index))
        nbrs = keep[self.core.law.graph.neighbours(self._me)] if self._active else np.array([], dtype=int)
        self._nbrs = np.asarray(nbrs, dtype=int)
        self._nbr_local = [(int(j), int(np.searchsorted(keep, j))) for j in self._nbrs]

    @property
    def active(self) -> bool:
        """Still in the formation."""
        return self._active

    def in_neighbours(self) -> np.ndarray:
        """0-based fleet indices this vehicle listens to, in the current (possibly reduced) graph."""
        return self._nbrs

    def advance_to(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Integrate phi_i, vd_hat_i up to t_s; returns them (to publish). Idempotent for one t_s."""
        state = self.core.advance_to(t_s)
        return state.phi[self._me].copy(), state.vd_hat[self._me].copy()

    def command(self, t_s: float, p: np.ndarray, fresh: bool,
                neighbours: Mapping[int, NeighbourState]) -> Command:
        """Tick k: own newest sample p (3,) at t_s (fresh: new since the last tick), and the
        in-neighbours' states by fleet index. Returns the Command with only this vehicle active."""
        core = self.core
        state = core.advance_to(t_s)
        law = core.law
        phi = np.zeros_like(state.phi)
        vd_hat = np.zeros_like(state.vd_hat)
        me = self._me
        phi[me], vd_hat[me] = state.phi[me], state.vd_hat[me]
        P = np.zeros((self.N, 3))
        P[self.index] = p
        for j, local in self._nbr_local:
            nb = neighbours.get(j)
            if nb is None:
                raise KeyError(f"no state from in-neighbour index {j}")
            phi[local], vd_hat[local] = nb.phi, nb.vd_hat
            P[j] = extrapolate_neighbour(law, local, nb.p, nb.vd_hat, nb.t_s, t_s)
        core.state = replace(state, phi=phi, vd_hat=vd_hat)
        mask = np.zeros(self.N, dtype=bool)
        mask[self.index] = fresh
        cmd = core.tick(t_s, Samples(mask, np.full(self.N, t_s), P))
        return _only(cmd, self.index)

    def drop(self, lost: np.ndarray) -> None:
        """The central watch's rule, unchanged: take the (N,) bool `lost` out of the formation, or
        raise GraphError / StabilityError when the rest fail the certificate (then every agent holds)."""
        self.core.drop(lost)
        self._index_graph()


def _only(cmd: Command, index: int) -> Command:
    """The command with every row but `index` inactive and zero."""
    on = bool(cmd.active[index])

    def row(a: np.ndarray) -> np.ndarray:
        out = np.zeros_like(a)
        if on:
            out[index] = a[index]
        return out

    return Command(cmd.t_s, row(cmd.active), row(cmd.u), row(cmd.theta), row(cmd.theta_dot), row(cmd.phi),
                   row(cmd.vd_hat), row(cmd.p_hat), row(cmd.v_hat), row(cmd.acceleration),
                   row(cmd.velocity), row(cmd.saturated))
