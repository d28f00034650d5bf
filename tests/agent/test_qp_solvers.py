"""Every local-QP backend against an independent solve (Clarabel), on hand-made problems and on
problems captured from the project's own runs (tests/golden/qp_*.npz, tests/golden/regen.py)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp

from agent.local_qp import LocalQP, StageCost, collision_normals
from agent.models import DoubleIntegrator2D
from agent.qp_solvers import OsqpSettings, PiqpSettings, QPData, SolverConfig, make_solver, solvers
from swarm.bench.solvers import Capture, objective, violation
from swarm.core.errors import ConfigError

clarabel = pytest.importorskip("clarabel")

GOLDEN = Path(__file__).resolve().parents[1] / "golden"
GAP = 1e-6  # relative objective gap to the reference that every backend must meet at tight settings
TIGHT = {
    # OSQP is first-order: 5e-7 with Ruiz scaling and polishing is what reaches 1e-6 on every fixture
    "osqp": SolverConfig("osqp", OsqpSettings(eps_abs=5e-7, eps_rel=5e-7, polish=True, scaling=10, max_iter=150_000)),
    "piqp": SolverConfig("piqp", piqp=PiqpSettings(eps_abs=1e-9, eps_rel=1e-9)),
    "piqp-multistage": SolverConfig("piqp", piqp=PiqpSettings(eps_abs=1e-9, eps_rel=1e-9, kkt="multistage")),
    "hybrid": SolverConfig("hybrid", OsqpSettings(eps_abs=1e-9, eps_rel=1e-9, polish=True), PiqpSettings(eps_abs=1e-9, eps_rel=1e-9), hybrid_cap=50),
}


def reference(st, d: QPData) -> tuple[np.ndarray, float]:
    """Clarabel on the QP as LocalQP states it: l <= Av <= u as equalities and two one-sided cones."""
    n = st.n
    A = sp.csc_matrix((d.a_vals, (st.a_rows, st.a_cols)), shape=(st.n_rows, n))
    eq = np.isfinite(d.l) & (d.l == d.u)
    up = np.isfinite(d.u) & ~eq
    lo = np.isfinite(d.l) & ~eq
    Ac = sp.vstack([A[eq], A[up], -A[lo]]).tocsc()
    b = np.concatenate([d.l[eq], d.u[up], -d.l[lo]])
    cones = [clarabel.ZeroConeT(int(eq.sum())), clarabel.NonnegativeConeT(int(up.sum() + lo.sum()))]
    s = clarabel.DefaultSettings()
    s.verbose = False
    s.tol_gap_abs = s.tol_gap_rel = s.tol_feas = 1e-11
    sol = clarabel.DefaultSolver(sp.diags(d.p_diag).tocsc(), d.q, Ac, b, cones, s).solve()
    v = np.asarray(sol.x)
    return v, objective(d, v)


def _gap(f: float, ref: float) -> float:
    return abs(f - ref) / max(1.0, abs(ref))


def _fixtures():
    return [Capture.load(p) for p in sorted(GOLDEN.glob("qp_*.npz"))]


def test_fixtures_cover_every_problem_family():
    fams = {c.family for c in _fixtures()}
    assert fams == {"mpc", "trajopt", "drones"}


@pytest.mark.parametrize("name", list(TIGHT))
def test_every_backend_solves_the_captured_problems_exactly(name):
    for cap in _fixtures():
        for seq in cap.sequences:
            b = make_solver(seq.structure, TIGHT[name])
            for d in seq.solves():
                _, ref = reference(seq.structure, d)
                sol = b.solve(d, None)
                assert sol.x is not None, (cap.family, name, sol.status)
                assert _gap(objective(d, sol.x), ref) < GAP, (cap.family, name, objective(d, sol.x), ref)
                assert violation(seq.structure, d, sol.x) < 1e-5


def test_piqp_at_its_default_settings_is_exact_too():
    """The default PIQP tolerance (1e-4) leaves gaps far below OSQP's default (1e-3) ones."""
    worst = {"osqp": 0.0, "piqp": 0.0}
    for cap in _fixtures():
        for seq in cap.sequences:
            for name in worst:
                b = make_solver(seq.structure, SolverConfig(name))
                for d in seq.solves():
                    _, ref = reference(seq.structure, d)
                    sol = b.solve(d, None)
                    worst[name] = max(worst[name], _gap(objective(d, sol.x), ref))
    assert worst["piqp"] < GAP
    assert worst["osqp"] > 10 * worst["piqp"]  # the reason for the second backend


def _small_qp(solver: SolverConfig, n_fixed: int = 0) -> LocalQP:
    """Three copies of a double integrator with collision rows and (optionally) FC-style fixed rows."""
    K = 10
    model = DoubleIntegrator2D(0.1, a_max=2.0)
    cost = StageCost(np.array([1.0, 0.5, 0, 0]), np.array([1.0, 1.0, 0.1, 0.1]), np.array([0.2, 0.2]), np.full(4, 5.0))
    m = 1 if n_fixed else 3
    pairs = [] if n_fixed else [(0, 1), (0, 2), (1, 2)]
    qp = LocalQP(model, K, m, {0: cost}, pairs, n_fixed=n_fixed, solver=solver, soft_collisions=50.0)
    A, B, c = model.linearize(np.zeros((K + 1, 4)), np.zeros((K, 2)))
    qp.set_dynamics(A, B, c)
    x0 = np.array([[0.0, 0.0, 0, 0], [0.6, 0.1, 0, 0], [0.2, 0.8, 0, 0]])[:m]
    for i in range(m):
        qp.set_initial_state(i, x0[i])
    rng = np.random.default_rng(3)
    z = x0[:, None, :] + np.linspace(0, 1, K + 1)[None, :, None] * np.array([1.0, 0.5, 0, 0])
    qp.set_penalties(np.full(m, 0.1), np.full(m, 0.001))
    qp.set_linear_terms(z, np.zeros((m, K, 2)), rng.normal(scale=0.01, size=z.shape), np.zeros((m, K, 2)))
    if pairs:
        n = collision_normals(z[[0, 0, 1]][:, 1:, :2], z[[1, 2, 2]][:, 1:, :2], np.array([1.0, 0.0]))
        qp.set_pair_rows(n, 0.5)
        qp.set_input_box(2, np.full((K, 2), 0.3), np.full((K, 2), 0.3))  # a pinned copy: lo = hi
    else:
        nrm = np.tile(np.array([1.0, 0.0]), (n_fixed, K, 1))
        active = np.zeros((n_fixed, K), dtype=bool)
        active[0, 3:] = True  # one neighbour's rows in range, the others free on both sides
        qp.set_fixed_rows(nrm, np.full((n_fixed, K), 0.2), active)
    return qp


@pytest.mark.parametrize("n_fixed", [0, 2])
@pytest.mark.parametrize("name", list(TIGHT))
def test_row_split_keeps_the_problem(name, n_fixed):
    """Equal-bound input boxes (pinned copies), soft rows and FC rows free on both sides reach
    every backend as the same QP."""
    qp = _small_qp(TIGHT[name], n_fixed)
    res = qp.solve()
    assert res.ok, res.status
    d = QPData(qp._p_cost + qp._pen_diag, qp._q, qp._vals, qp.l, qp.u)
    _, ref = reference(qp.structure, d)
    assert _gap(objective(d, qp.last_x), ref) < GAP


def test_hybrid_hands_a_capped_solve_to_piqp_and_keeps_osqp_warm():
    """OSQP cannot reach 1e-6 in 5 cold iterations: PIQP solves it. Warm-started from PIQP's
    primal and dual point (the duals mapped to OSQP's sign convention), OSQP then passes its
    own test at its first check, on the same data."""
    cfg = SolverConfig("hybrid", OsqpSettings(eps_abs=1e-6, eps_rel=1e-6), PiqpSettings(eps_abs=1e-9, eps_rel=1e-9), hybrid_cap=5)
    qp = _small_qp(cfg)
    res = qp.solve()
    assert res.fallback and res.ok and qp.fallbacks == 1
    d = QPData(qp._p_cost + qp._pen_diag, qp._q, qp._vals, qp.l, qp.u)
    _, ref = reference(qp.structure, d)
    assert _gap(objective(d, qp.last_x), ref) < GAP
    again = qp.solve()
    assert not again.fallback and again.status == "solved", again.status


@pytest.mark.parametrize("name", ["osqp", "piqp", "hybrid"])
def test_a_passed_deadline_caps_the_solve_then_clearing_it_converges(name):
    import time

    qp = _small_qp(TIGHT[name])
    qp.deadline = time.perf_counter() - 1.0
    capped = qp.solve()
    assert capped.capped and capped.ok and qp.capped == 1
    qp.deadline = None
    full = qp.solve()
    assert full.ok and not full.capped
    d = QPData(qp._p_cost + qp._pen_diag, qp._q, qp._vals, qp.l, qp.u)
    _, ref = reference(qp.structure, d)
    assert _gap(objective(d, qp.last_x), ref) < GAP


def test_capture_round_trip(tmp_path):
    cap = _fixtures()[0]
    cap.save(tmp_path / "c.npz")
    back = Capture.load(tmp_path / "c.npz")
    assert (back.family, back.source) == (cap.family, cap.source)
    for a, b in zip(cap.sequences, back.sequences):
        assert np.array_equal(a.structure.a_rows, b.structure.a_rows) and np.array_equal(a.structure.var_stage, b.structure.var_stage)
        for (ka, ea), (kb, eb) in zip(a.events, b.events):
            assert ka == kb
            if ka == "warm":
                assert np.array_equal(ea, eb)
            else:
                assert all(np.array_equal(getattr(ea, f), getattr(eb, f)) for f in ("p_diag", "q", "a_vals", "l", "u"))


def test_bad_solver_settings_are_refused_with_the_allowed_values():
    with pytest.raises(ConfigError, match="one of osqp, piqp, hybrid"):
        SolverConfig("gurobi")
    with pytest.raises(ConfigError, match="piqp.kkt"):
        PiqpSettings(kkt="dense")
    with pytest.raises(ConfigError, match="hybrid_cap"):
        SolverConfig("hybrid", hybrid_cap=0)
    assert set(solvers()) == {"osqp", "piqp", "hybrid"}
