"""Cost of one controller-plus-observer tick at N = 6, 100, 1000: batched numpy vs per-vehicle filterpy.

Run: python benchmarks/bench_control.py [--repeats R]
The tick is what the coordinator does at 50 Hz: Kalman bank step (every vehicle has a new sample,
per-vehicle dt), control_outputs (law 28, distributed reference observer), advance. Both variants
share the controller; they differ in the observer backend. Figures are medians of R runs, printed
as microseconds per vehicle-tick and as the filterpy / batched ratio measured in the same run.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from swarm_mav.control.controller import ControlLaw, ControllerState, advance, control_outputs
from swarm_mav.control.formation import TanhFormation, shape_offsets
from swarm_mav.control.graph import Graph
from swarm_mav.control.observers import KalmanBank
from swarm_mav.control.reference import TanhPulseReference


def make(N: int, backend: str):
    n = 2
    graph = Graph.circulant(N, [1, 2, 5] if N > 5 else [1])
    d0 = shape_offsets("polygon", N, n, radius_m=10.0)
    d1 = shape_offsets("line", N, n, spacing_m=2.0) - d0
    pins = np.zeros(N, bool)
    pins[::5] = True
    law = ControlLaw(graph, 2.0, 4.0, 2.0, TanhFormation(d0, d1, 0.25, 6.0),
                     TanhPulseReference(np.array([0.6, 0.0]), np.array([-0.1, 0.2]), 10.0, 30.0), pins, 5.0)
    rng = np.random.default_rng(0)
    p = rng.normal(scale=5.0, size=(N, n))
    bank = KalmanBank(p, np.zeros((N, n)), accel_noise_std_mps2=1.0, position_noise_std_m=0.02, backend=backend)
    return law, bank, p, rng


def run(N: int, backend: str, ticks: int) -> float:
    law, bank, p, rng = make(N, backend)
    state = ControllerState.zeros(N, 2)
    u = np.zeros((N, 2))
    mask = np.ones(N, bool)
    jitter = rng.uniform(-0.002, 0.002, size=(ticks, N))
    t0 = time.perf_counter()
    for k in range(1, ticks + 1):
        t = k * 0.02
        bank.step(p, t + jitter[k - 1], mask, u)  # newest samples, per-vehicle timestamps
        out = control_outputs(state, t, p, bank.v_hat, law)
        state = advance(state, out, 0.02, law)
        u = out.u
    return (time.perf_counter() - t0) / ticks


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    print(f"{'N':>6} {'batched us/tick':>16} {'us/vehicle-tick':>16} {'filterpy us/vehicle-tick':>25} {'ratio':>7}")
    for N in (6, 100, 1000):
        ticks_b = max(50, 20000 // N)
        ticks_f = max(5, 2000 // N)
        b = statistics.median(run(N, "batched", ticks_b) for _ in range(args.repeats))
        f = statistics.median(run(N, "filterpy", ticks_f) for _ in range(max(1, args.repeats // 2)))
        print(f"{N:>6} {b * 1e6:>16.1f} {b * 1e6 / N:>16.2f} {f * 1e6 / N:>25.2f} {f / b:>7.1f}x")


if __name__ == "__main__":
    main()
