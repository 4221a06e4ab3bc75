"""What a flight did, in the numbers the fidelity targets compare: one function for a real record
and for a mock run, so that both are measured the same way.

Time zero is the start of formation control (the first setpoint). The formation error is
max_ij ||(p_i - δ_i(t)) - (p_j - δ_j(t))|| of the telemetry positions (mission frame), on the
formation axes, each vehicle's newest sample at the telemetry of vehicle 1.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np
from scipy.spatial.distance import pdist

__all__ = ["Behaviour", "record_behaviour"]


@dataclass(frozen=True)
class Behaviour:
    t: np.ndarray  # s since control start
    formation_error: np.ndarray  # m
    min_separation: np.ndarray  # m, horizontal
    separation_limit_m: float
    breach_s: float | None  # first time below the separation limit

    def error_at(self, t_s: float) -> float:
        return float(np.interp(t_s, self.t, self.formation_error))

    def rms_after(self, t_s: float) -> float:
        sel = self.t >= t_s
        return float(np.sqrt(np.mean(self.formation_error[sel] ** 2)))

    def max_after(self, t_s: float) -> float:
        return float(np.max(self.formation_error[self.t >= t_s]))


def record_behaviour(path: str | os.PathLike[str]) -> Behaviour:
    """The Behaviour of a swarm-mav record (a real flight or a mock run)."""
    import yaml

    from swarm_mav.mission import parse_mission
    from swarm_mav.record.reader import open_record
    from swarm_mav.scenario import build_scenario

    with open_record(path) as rec:
        tel, sp = rec.series("telemetry"), rec.series("setpoint")
        text = rec.mission_text
    mission = parse_mission(yaml.safe_load(text), text=text)
    sc = build_scenario(mission, check=False)
    n = sc.dimension
    t0 = min(float(s["t_ns"][0]) for s in sp.values()) / 1e9
    sysids = sorted(tel)
    ref = tel[sysids[0]]
    t = ref["t_ns"] / 1e9
    t = t[(t >= t0)]
    P = np.empty((len(t), len(sysids), n))
    for j, sid in enumerate(sysids):
        ts = tel[sid]["t_ns"] / 1e9
        pm = np.asarray(tel[sid]["position_mission"], float)[:, :n]
        ok = np.isfinite(pm).all(axis=1)
        idx = np.clip(np.searchsorted(ts[ok], t, side="right") - 1, 0, ok.sum() - 1)
        P[:, j] = pm[ok][idx]
    tm = t - t0
    delta = np.array([sc.law.formation.delta(x) for x in tm])
    err = np.array([pdist(e).max() for e in P - delta])
    sep = np.array([pdist(x[:, :2]).min() for x in P])
    limit = mission.safety.min_separation_m
    below = np.nonzero(sep < limit)[0]
    return Behaviour(tm, err, sep, limit, float(tm[below[0]]) if below.size else None)
