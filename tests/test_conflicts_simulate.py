"""The conflict corpus (missions/conflicts/) through `simulate`'s sampled loop (the coordinator's own
FlightCore against an exact plant): separation on every tick, setpoints within the limits,
convergence as without the filter; the filter is bit for bit inactive where nothing conflicts;
random fleets and shapes (hypothesis) never violate the separation."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from swarm_mav.flight import Tick
from swarm_mav.mission import Mission, load_mission, parse_mission
from swarm_mav.safety import min_separation
from swarm_mav.scenario import build_scenario
from swarm_mav.simulate import simulate

CONFLICTS = Path(__file__).resolve().parents[1] / "missions" / "conflicts"


def _with(m: Mission, *, filter_type: str | None = None, assign: str | None = None) -> Mission:
    if filter_type is not None:
        m = dataclasses.replace(m, safety=dataclasses.replace(
            m.safety, filter=dataclasses.replace(m.safety.filter, type=filter_type)))
    if assign is not None:
        m = dataclasses.replace(m, formation=dataclasses.replace(m.formation, assign=assign))
    return m


def _fly(m: Mission):
    """simulate's sampled loop, watching every tick: (result, closest pair, max |a|, max |v|, ticks)."""
    seen = {"sep": np.inf, "acc": 0.0, "vel": 0.0, "active": 0, "braked": 0}

    def on_tick(tk: Tick) -> None:
        seen["sep"] = min(seen["sep"], min_separation(tk.samples.p))  # the plant's true positions (no noise)
        seen["acc"] = max(seen["acc"], float(np.linalg.norm(tk.command.acceleration, axis=1).max()))
        seen["vel"] = max(seen["vel"], float(np.linalg.norm(tk.command.velocity, axis=1).max()))
        if tk.command.safety is not None:
            seen["active"] += int(tk.command.safety.result.active.sum())
            seen["braked"] += int(tk.command.safety.result.braked.sum())

    r = simulate(build_scenario(m), sample_dt=0.1, loop="sampled", on_tick=on_tick)
    return r, seen


def _final_error(r) -> float:
    return float(r.metrics()["formation_error"][-1])


@pytest.mark.parametrize("name", ["headon2", "line_triangle3", "v_to_line5", "antipodal24", "fence_flock6"])
@pytest.mark.parametrize("mode", ["acceleration", "velocity"])
def test_conflict_corpus_is_safe_and_converges(name, mode):
    m = load_mission(CONFLICTS / f"{name}.yaml")
    m = dataclasses.replace(m, setpoint=dataclasses.replace(m.setpoint, mode=mode))
    r, seen = _fly(m)
    sp = m.setpoint
    assert seen["sep"] >= m.safety.min_separation_m
    assert seen["acc"] <= sp.max_accel_mps2 and seen["vel"] <= sp.max_speed_mps
    p = r.p
    assert np.hypot(p[..., 0], p[..., 1]).max() <= m.safety.geofence_radius_m
    assert seen["active"] > 0
    met = r.metrics()
    assert met["min_separation_m"] >= m.safety.min_separation_m and met["safety_filter_active_fraction"] > 0
    free, _ = _fly(_with(m, filter_type="off"))
    # the same formation at the end as without the filter (which, here, collides on the way)
    assert _final_error(r) < 1e-3 and _final_error(free) < 1e-3
    if name != "fence_flock6":  # and without it the conflict is real
        assert min(min_separation(pk) for pk in free.p) < m.safety.min_separation_m


@pytest.mark.slow
@pytest.mark.timeout(900)
@pytest.mark.parametrize("mode", ["acceleration", "velocity"])
def test_grid_swap_100_is_safe(mode):
    m = load_mission(CONFLICTS / "grid_swap100.yaml")
    # velocity mode: the single-integrator barrier passes the grids slowly (0.038 m at 80 s, 1.3e-4 at 100 s)
    m = dataclasses.replace(m, setpoint=dataclasses.replace(m.setpoint, mode=mode),
                            duration_s=m.duration_s if mode == "acceleration" else 100.0)
    r, seen = _fly(m)
    assert seen["sep"] >= m.safety.min_separation_m
    assert seen["acc"] <= m.setpoint.max_accel_mps2 and seen["vel"] <= m.setpoint.max_speed_mps
    assert _final_error(r) < 1e-2


def test_auto_assignment_line_to_triangle_needs_no_filter_and_is_bit_for_bit():
    m = _with(load_mission(CONFLICTS / "line_triangle3.yaml"), assign="auto")
    on, seen = _fly(m)
    off, _ = _fly(_with(m, filter_type="off"))
    assert seen["active"] == 0  # no crossing: the filter never acts ...
    for key in ("p", "v", "u", "theta", "p_hat", "v_hat"):  # ... and changes nothing, bit for bit
        assert getattr(on, key).tobytes() == getattr(off, key).tobytes(), key
    by_index, seen_idx = _fly(_with(m, assign="none"))
    assert seen_idx["active"] > 0  # by index, vehicles 2 and 3 swap sides and the filter acts


def test_paper_formation_with_the_filter_on_still_converges():
    """The paper's mission flies filter: off (its first 0.3 s passes vehicles 9 cm apart); with the
    filter on the transient changes but the formation settles to the same error."""
    path = Path(__file__).resolve().parents[1] / "missions" / "paper_formation.yaml"
    m = load_mission(path)
    on = simulate(build_scenario(_with(m, filter_type="cbf")), sample_dt=0.1, loop="sampled")
    off = simulate(build_scenario(m), sample_dt=0.1, loop="sampled")
    assert _final_error(off) < 1e-3 and _final_error(on) < 1e-3
    assert on.metrics()["min_separation_m"] > off.metrics()["min_separation_m"]


def _random_mission(n: int, seed: int) -> Mission:
    rng = np.random.default_rng(seed)
    pts: list[np.ndarray] = []
    while len(pts) < n:  # homes at least 2.5 m apart in a 20 m square
        c = rng.uniform(-10, 10, size=2)
        if all(np.linalg.norm(c - q) >= 2.5 for q in pts):
            pts.append(c)
    kind = ["polygon", "line", "grid", "v"][int(rng.integers(4))]
    size = {"polygon": {"radius_m": float(max(3.0, 0.6 * n))}}.get(kind, {"spacing_m": 3.0})
    return parse_mission({
        "version": 1, "name": f"random{n}", "duration_s": 12.0,
        "vehicles": {"count": n, "initial_positions": np.array(pts).tolist()},
        "graph": {"topology": "complete"},
        "formation": {"type": "constant", "assign": "none", "shape": {"kind": kind, **size}},
        "controller": {"k": 1.0, "gamma": 2.0, "c": 0.5},
        "setpoint": {"mode": "acceleration", "max_accel_mps2": 3.0, "max_speed_mps": 3.0},
        "safety": {"min_separation_m": 1.0, "geofence_radius_m": 60.0},
    })


@settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(n=st.integers(2, 30), seed=st.integers(0, 2**31 - 1))
def test_random_fleets_never_violate(n, seed):
    m = _random_mission(n, seed)
    _, seen = _fly(m)
    assert seen["sep"] >= m.safety.min_separation_m  # a violation never; a brake is reported
    assert seen["acc"] <= m.setpoint.max_accel_mps2


def test_a_filtered_mission_is_flown_by_the_sampled_loop_with_its_rules():
    """The continuous loop runs the filter without the right-hand and deadlock rules (its
    right-hand side has no memory: docs/theory.md), so `--loop auto` never picks it for a filtered
    mission, even with an observer it would integrate; with the filter off it does."""
    from swarm_mav.simulate import resolve_loop

    m = load_mission(CONFLICTS / "headon2.yaml")
    m = dataclasses.replace(m, observer=dataclasses.replace(m.observer, type="luenberger"))
    assert resolve_loop("auto", build_scenario(m)) == "sampled"
    assert resolve_loop("auto", build_scenario(_with(m, filter_type="off"))) == "continuous"
