"""The control core's public API is explicit (__all__) and pure (no I/O imports)."""

import ast
import importlib
from pathlib import Path

import pytest

import swarm_mav.control as control

API = {
    "graph": {"Graph"},
    "formation": {"Formation", "ConstantFormation", "TanhFormation", "PiecewiseFormation", "smoothstep5",
                  "shape_offsets", "SHAPE_KINDS"},
    "reference": {"Reference", "ZeroReference", "ConstantReference", "TanhPulseReference", "PiecewiseReference"},
    "controller": {"ControlLaw", "ControllerState", "Outputs", "control_outputs", "advance", "OutputTerms",
                   "output_terms", "outputs_from"},
    "observers": {"luenberger_rhs", "luenberger_discrete_gains", "luenberger_step", "luenberger_predict",
                  "luenberger_correct", "predict", "update",
                  "kalman_predict", "kalman_update", "KalmanState", "kalman_init", "kalman_step", "KalmanBank",
                  "kalman_steady_state", "equivalent_xi", "reference_observer_rhs"},
    "certificate": {"q_matrix", "build_a_sigma", "Mode", "Certificate", "certify", "sampled_loop_matrix",
                    "with_sampled_check"},
    "spectrum": {"LaplacianSpectrum", "laplacian_spectrum", "circulant_offsets", "circulant_eigenvalues",
                 "pinned_spectrum", "reduced", "slowest_rate", "best_circulant", "DENSE_MAX_VEHICLES",
                 "CIRCULANT_METHOD"},
    "modal": {"modal_tick_matrices", "modal_spectral_radius"},
    "jumps": {"JUMP_MIN_M", "JUMP_SPEED_MPS", "JUMP_SUDDEN", "innovations", "jumped", "predicted",
              "reset_positions"},
}
ALLOWED_IMPORTS = {"numpy", "scipy", "filterpy", "swarm_mav", "__future__", "math", "dataclasses", "typing",
                   "collections", "functools",
                   "weakref", "itertools",  # weakref: a per-graph spectrum cache; neither does I/O
                   "daqp", "osqp"}  # the safety filter's QP solvers: pure numerics


@pytest.mark.parametrize("name", sorted(API))
def test_all_is_pinned(name):
    module = importlib.import_module(f"swarm_mav.control.{name}")
    assert set(module.__all__) == API[name]
    for symbol in module.__all__:
        assert hasattr(module, symbol)


@pytest.mark.parametrize("path", sorted(Path(control.__file__).parent.glob("*.py")), ids=lambda p: p.name)
def test_core_imports_no_io(path):
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            roots = {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            roots = {(node.module or "").split(".")[0]}
            if node.module and node.module.startswith("swarm_mav") and not (
                    node.module.startswith("swarm_mav.control") or node.module == "swarm_mav.errors"):
                pytest.fail(f"{path.name} imports {node.module}")
        else:
            continue
        assert roots <= ALLOWED_IMPORTS, (path.name, roots)
