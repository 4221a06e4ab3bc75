"""Large swarms: `check` (certificate + suggestion) and `simulate` wall time at N = 100, 1,000, 3,000.

Run: python benchmarks/bench_scale.py [--sizes 100,1000,3000] [--duration 10]

check: the spectral route (circulant closed form / ARPACK, per-eigenvalue sampled check) against
the dense route it replaced (LAPACK on the (N-1) x (N-1) ``Q L Q'``, plus the whole (5N x 5N) tick
up to 300 vehicles, above which it used to skip the sampled check), in the same run; the dense
baseline is skipped above --dense-max vehicles (O(N^3)).
Also the `swarm-mav check` subprocess as a user sees it (imports included), and the autopilot-model
certificate (px4, velocity setpoints: 16 loop evaluations) batched against the per-mode loop it
replaced (one matrix build and one eigvals per Laplacian eigenvalue), up to --dense-max vehicles.
Missions above 255 vehicles fly on networks of 250 sysids.
simulate: mission seconds per wall second of the sampled loop (the coordinator's FlightCore, Kalman
observer; with the safety filter, as flown, and without it) and of the continuous loop (solve_ivp,
filter off: the filter is per tick), on a circulant graph the suggestion picked.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from swarm_mav.control import autopilot_certificate as ac
from swarm_mav.control.certificate import MAX_SAMPLED_CHECK_N, _dense_radius, q_matrix
from swarm_mav.control.spectrum import best_circulant
from swarm_mav.mission import load_mission
from swarm_mav.scenario import build_scenario
from swarm_mav.simulate import simulate


def mission_text(N: int, offsets: list[int], observer: str, duration_s: float, safety_filter: str = "cbf") -> str:
    cols = int(np.ceil(np.sqrt(N)))
    pos = [[4.0 * (i % cols), 4.0 * (i // cols)] for i in range(N)]
    obs = ("{type: luenberger, xi1: 6.0, xi2: 5.0}" if observer == "luenberger" else
           "{type: kalman, initial: measured, accel_noise_std_mps2: 1.0, position_noise_std_m: 0.02}")
    per = 250  # sysids per MAVLink network, as in missions/swarm1000.yaml
    nets = "" if N <= 255 else ", networks: [" + ", ".join(
        f'{{sysids: "1-{min(per, N - j)}"}}' for j in range(0, N, per)) + "]"
    return f"""version: 1
name: bench{N}
duration_s: {duration_s}
vehicles: {{count: {N}, autopilot: px4, initial_positions: {pos}{nets}}}
graph: {{topology: circulant, offsets: {offsets}}}
formation: {{type: constant, shape: {{kind: grid, spacing_m: 5.0, columns: {cols}}}}}
controller: {{k: 5.0, gamma: 5.0, c: 2.0}}
observer: {obs}
setpoint: {{mode: acceleration, max_accel_mps2: 50.0, max_speed_mps: 50.0}}
safety: {{geofence_radius_m: 100000.0, max_altitude_m: 100.0, filter: {safety_filter}}}
"""


def timed(fn) -> tuple[float, object]:
    t0 = time.perf_counter()
    out = fn()
    return time.perf_counter() - t0, out


def _per_mode_loop(lams, k, gamma, c, xi1, xi2, model, mode, delay_s, mirror=False, xi3=None):  # type: ignore[no-untyped-def]
    """The autopilot certificate's route before the batching: one build and one eigvals per λ
    (every λ solved, so ``mirror`` changes nothing)."""
    one = np.ones(1)
    return np.stack([np.linalg.eigvals(ac._mode_matrix(np.array([[lam]]), one * k, one * gamma, c, one * xi1,
                                                       one * xi2, model, mode, delay_s,
                                                       None if xi3 is None else one * xi3)) for lam in lams])


def bench_autopilot(scenario, slow: bool) -> tuple[float, float | None]:  # type: ignore[no-untyped-def]
    """(batched s, per-mode loop s or None): certify_with_autopilot with the px4 model, as check runs it."""
    from sitl_mock.vehicle_model import load_model

    law = scenario.law
    model = ac.LoopModel.from_vehicle_model(load_model("px4"))

    def run() -> object:
        return ac.certify_with_autopilot(law.graph, law.k, law.gamma, law.c, scenario.xi1, scenario.xi2, model,
                                         "velocity", scenario.dt_s, scenario.certificate.decay_rate, 3.0)

    t_fast, fast = timed(run)
    if not slow:
        return t_fast, None
    batched = ac.mode_eigenvalues
    ac.mode_eigenvalues = _per_mode_loop  # type: ignore[assignment]
    try:
        t_slow, old = timed(run)
    finally:
        ac.mode_eigenvalues = batched
    # the same certificate either way (to rounding: A0 + λ A1 against the matrix built at λ)
    assert old.warnings == fast.warnings and old.delay_margin_s == fast.delay_margin_s, (old, fast)  # type: ignore[attr-defined]
    assert abs(old.decay_rate - fast.decay_rate) < 1e-9, (old, fast)  # type: ignore[attr-defined]
    return t_fast, t_slow


def bench_check(path: Path, dense_max: int) -> dict[str, float | None]:
    mission = load_mission(str(path))
    t_build, scenario = timed(lambda: build_scenario(mission, check=False))
    t_cert, cert = timed(lambda: scenario.certificate)
    N = scenario.n_vehicles
    dense = None
    if dense_max >= N:  # the old route: LAPACK on Q L Q', and on the whole tick up to 300 vehicles
        Q = q_matrix(N)
        L = np.asarray(scenario.graph.laplacian)
        dense, _ = timed(lambda: np.linalg.eigvals(Q @ L @ Q.T))
        if N <= MAX_SAMPLED_CHECK_N:
            t_tick, _ = timed(lambda: _dense_radius(scenario.law, scenario.dt_s,
                                                    *scenario.discrete_observer_gains()))
            dense += t_tick
    t_cli, r = timed(lambda: subprocess.run([sys.executable, "-m", "swarm_mav.cli", "check", str(path),
                                             "--settle-s", "30"], capture_output=True, text=True, check=False))
    assert r.returncode == 0, r.stderr
    t_ap, t_ap_slow = bench_autopilot(scenario, dense_max >= N)
    return {"build": t_build, "certificate": t_cert, "dense": dense, "cli": t_cli, "ap": t_ap, "ap_slow": t_ap_slow,
            "sampled": cert.sampled_spectral_radius is not None}  # type: ignore[attr-defined]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="100,1000,3000")
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--dense-max", type=int, default=1000)
    ap.add_argument("--no-continuous-above", type=int, default=1000)
    a = ap.parse_args()
    print(f"load average {os.getloadavg()[0]:.2f} (nproc {os.cpu_count()})")
    print("| N | certificate s | dense route s | ratio | autopilot cert. s | per-mode loop s | ratio | check CLI s "
          "| sampled × real time | same, filter off | continuous × real time |")
    print("|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    with tempfile.TemporaryDirectory() as tmp:
        for N in (int(s) for s in a.sizes.split(",")):
            offsets, _ = best_circulant(N, 3)
            kal, kal_off, lue = (Path(tmp) / f"{x}{N}.yaml" for x in ("k", "ko", "l"))
            kal.write_text(mission_text(N, list(offsets), "kalman", a.duration))
            kal_off.write_text(mission_text(N, list(offsets), "kalman", a.duration, "off"))
            lue.write_text(mission_text(N, list(offsets), "luenberger", a.duration, "off"))
            c = bench_check(lue, a.dense_max)
            t_s, _ = timed(lambda: simulate(build_scenario(load_mission(str(kal))), loop="sampled"))  # noqa: B023
            t_o, _ = timed(lambda: simulate(build_scenario(load_mission(str(kal_off))), loop="sampled"))  # noqa: B023
            if a.no_continuous_above >= N:
                t_c, _ = timed(lambda: simulate(build_scenario(load_mission(str(lue))), loop="continuous"))  # noqa: B023
                cont = f"{a.duration / t_c:.1f}"
            else:
                cont = "—"
            dense = "—" if c["dense"] is None else f"{c['dense']:.2f}"
            ratio = "—" if c["dense"] is None else f"{c['dense'] / c['certificate']:.0f}×"  # type: ignore[operator]
            slow = "—" if c["ap_slow"] is None else f"{c['ap_slow']:.2f}"
            ap_ratio = "—" if c["ap_slow"] is None else f"{c['ap_slow'] / c['ap']:.0f}×"  # type: ignore[operator]
            print(f"| {N:,} | {c['certificate']:.3f} | {dense} | {ratio} | {c['ap']:.3f} | {slow} | {ap_ratio} | "
                  f"{c['cli']:.2f} | {a.duration / t_s:.1f} | {a.duration / t_o:.1f} | {cont} |", flush=True)
    root = Path(__file__).resolve().parents[1]
    cmd = [sys.executable, "-m", "swarm_mav.cli", "check", "missions/swarm1000.yaml"]
    t_1000, r = timed(lambda: subprocess.run(cmd, capture_output=True, text=True, check=False, cwd=root))
    assert r.returncode == 0, r.stderr
    print(f"swarm-mav check missions/swarm1000.yaml: {t_1000:.2f} s wall (the issue's bound: 10 s)")
    print(f"load average {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
