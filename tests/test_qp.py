"""The working-set QP: backends agree with each other and with scipy; bounds; errors."""

import warnings

import numpy as np
import pytest
from scipy.optimize import minimize

from structpose.learners.qp import (QP_SOLVERS, QPError, QPFallbackWarning, qp_primal_dual,
                                    solve_qp)


def _random_qp(seed, m=12, d=6, n_slacks=3):
    rng = np.random.RandomState(seed)
    G = rng.randn(m, d)
    b = rng.rand(m)
    slack = rng.randint(0, n_slacks, m)
    lb = np.full(d, -np.inf)
    lb[: d // 2] = rng.randn(d // 2) * 0.5
    return G, b, slack, n_slacks, lb


def _scipy_reference(G, b, slack, n_slacks, C, lb):
    d = G.shape[1]

    def objective(z):
        return 0.5 * z[:d] @ z[:d] + C * z[d:].sum()

    def gradient(z):
        return np.r_[z[:d], np.full(n_slacks, C)]

    constraints = [{"type": "ineq", "fun": lambda z: G @ z[:d] + z[d:][slack] - b,
                    "jac": lambda z: np.hstack([G, np.eye(n_slacks)[slack]])}]
    bounds = [(lo if np.isfinite(lo) else None, None) for lo in lb] + [(0, None)] * n_slacks
    start = np.r_[np.maximum(lb, 0), np.full(n_slacks, 10.0)]
    res = minimize(objective, start, jac=gradient, constraints=constraints, bounds=bounds,
                   method="SLSQP", options={"ftol": 1e-14, "maxiter": 2000})
    return res.fun, res.x[:d]


@pytest.mark.parametrize("seed", range(4))
def test_backends_agree_with_scipy(seed):
    G, b, slack, n_slacks, lb = _random_qp(seed)
    C = 0.7
    ref_obj, ref_w = _scipy_reference(G, b, slack, n_slacks, C, lb)
    for solver in QP_SOLVERS:
        res = solve_qp(G, b, slack, C, n_slacks=n_slacks, lower_bounds=lb, solver=solver,
                       tol=1e-9)
        assert res.status == "optimal" or res.status == "solved", (solver, res.status)
        assert res.primal == pytest.approx(ref_obj, rel=1e-6), solver
        np.testing.assert_allclose(res.w, ref_w, atol=1e-4, err_msg=solver)
        assert res.dual <= res.primal + 1e-12
        assert res.gap <= 1e-6 * res.primal


@pytest.mark.parametrize("solver", QP_SOLVERS)
def test_lower_bounds_hold_exactly_when_active(solver):
    G, b, slack, n_slacks, _ = _random_qp(7)
    lb = np.full(G.shape[1], -np.inf)
    lb[:3] = 2.0                      # far above the unconstrained solution: active
    res = solve_qp(G, b, slack, 1.0, n_slacks=n_slacks, lower_bounds=lb, solver=solver)
    assert np.all(res.w[:3] >= 2.0)              # exactly, not up to a tolerance
    np.testing.assert_allclose(res.w[:3], 2.0, atol=1e-6)
    primal, dual, xi = qp_primal_dual(G, b, slack, n_slacks, 1.0, lb, res.w, res.alpha)
    assert primal == pytest.approx(res.primal)
    np.testing.assert_allclose(xi, res.xi)


@pytest.mark.parametrize("solver", QP_SOLVERS)
def test_warm_start_reaches_the_same_solution(solver):
    G, b, slack, n_slacks, lb = _random_qp(3)
    first = solve_qp(G[:8], b[:8], slack[:8], 0.5, n_slacks=n_slacks, lower_bounds=lb,
                     solver=solver, tol=1e-9)
    cold = solve_qp(G, b, slack, 0.5, n_slacks=n_slacks, lower_bounds=lb, solver=solver,
                    tol=1e-9)
    warm = solve_qp(G, b, slack, 0.5, n_slacks=n_slacks, lower_bounds=lb, solver=solver,
                    tol=1e-9, warm_start=(first.w, np.r_[first.alpha, np.zeros(4)]))
    assert warm.primal == pytest.approx(cold.primal, rel=1e-7)


def test_empty_working_set_gives_the_bounded_minimum_norm_point():
    lb = np.array([-np.inf, 0.5, -1.0])
    for solver in QP_SOLVERS:
        res = solve_qp(np.zeros((0, 3)), np.zeros(0), np.zeros(0, int), 1.0, n_slacks=1,
                       lower_bounds=lb, solver=solver)
        np.testing.assert_allclose(res.w, [0.0, 0.5, 0.0], atol=1e-8)
        assert res.primal == pytest.approx(0.125) and res.dual == pytest.approx(0.125)


def test_non_optimal_status_falls_back_to_dcd_with_a_warning():
    G, b, slack, n_slacks, lb = _random_qp(5)
    ref = solve_qp(G, b, slack, 1.0, n_slacks=n_slacks, lower_bounds=lb, solver="dcd",
                   tol=1e-9)
    with pytest.warns(QPFallbackWarning, match="re-solving"):
        res = solve_qp(G, b, slack, 1.0, n_slacks=n_slacks, lower_bounds=lb, solver="osqp",
                       max_iter=1, solver_options={"polishing": False}, tol=1e-9)
    assert res.solver == "dcd" and "fallback" in res.status
    assert res.primal == pytest.approx(ref.primal, rel=1e-7)


def test_unsolved_dcd_raises():
    G, b, slack, n_slacks, lb = _random_qp(5, m=40, d=10)
    with pytest.raises(QPError, match="dcd"):
        solve_qp(G, b, slack, 100.0, n_slacks=n_slacks, lower_bounds=lb, solver="dcd",
                 max_iter=1, tol=1e-12)


@pytest.mark.parametrize("kwargs, match", [
    (dict(G=np.full((2, 2), np.nan)), "finite"),
    (dict(b=np.ones(3)), "b must have shape"),
    (dict(C=0.0), "C must be a positive"),
    (dict(C=-1.0), "C must be a positive"),
    (dict(slack=np.array([0, 5])), "slack indices"),
    (dict(lower_bounds=np.array([np.inf, 0])), "lower_bounds"),
    (dict(solver="gurobi"), "solver must be one of"),
])
def test_bad_input_raises(kwargs, match):
    args = dict(G=np.eye(2), b=np.ones(2), slack=np.array([0, 1]), C=1.0)
    solver = kwargs.pop("solver", "osqp")
    lower_bounds = kwargs.pop("lower_bounds", None)
    args.update(kwargs)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(ValueError, match=match):
            solve_qp(args["G"], args["b"], args["slack"], args["C"], n_slacks=2,
                     lower_bounds=lower_bounds, solver=solver)


@pytest.mark.parametrize("solver", QP_SOLVERS)
@pytest.mark.parametrize("tol", [0, 0.0, -1e-3, np.nan, np.inf, "1e-3", True])
def test_non_positive_tol_is_refused(solver, tol):
    G, b, slack, n_slacks, lb = _random_qp(0)
    with pytest.raises(ValueError, match="tol must be a positive finite number"):
        solve_qp(G, b, slack, 1.0, n_slacks=n_slacks, lower_bounds=lb, solver=solver, tol=tol)


@pytest.mark.parametrize("solver", QP_SOLVERS)
@pytest.mark.parametrize("max_iter", [0, -5, 2.5, True])
def test_max_iter_below_one_is_refused(solver, max_iter):
    G, b, slack, n_slacks, lb = _random_qp(0)
    with pytest.raises(ValueError, match="max_iter must be None"):
        solve_qp(G, b, slack, 1.0, n_slacks=n_slacks, lower_bounds=lb, solver=solver,
                 max_iter=max_iter)


@pytest.mark.parametrize("solver", QP_SOLVERS)
@pytest.mark.parametrize("scale", [1e50, 1e150, 1e200])
def test_badly_scaled_inputs_are_refused_with_a_value_error(solver, scale):
    G, b, slack, n_slacks, lb = _random_qp(0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(ValueError, match="too badly scaled for float64"):
            solve_qp(G * scale, b, slack, 1.0, n_slacks=n_slacks, lower_bounds=lb,
                     solver=solver)
    with pytest.raises(ValueError, match="lower_bounds are too large"):
        solve_qp(G, b, slack, 1.0, n_slacks=n_slacks, lower_bounds=np.full(G.shape[1], 1e200),
                 solver=solver)


def test_the_scale_limit_is_on_c_times_the_squared_features():
    G, b, slack, n_slacks, lb = _random_qp(0)
    # features of 1e60 with C = 1e-120 pose the problem of C = 1 on G: not refused
    res = solve_qp(G * 1e60, b, slack, 1e-120, n_slacks=n_slacks, solver="dcd")
    assert np.isfinite(res.w).all() and res.dual <= res.primal


@pytest.mark.parametrize("options, status", [
    ({"eps_abs": 0.0, "eps_rel": 0.0}, r"OSQPException 2 \(OSQP_SETTINGS_VALIDATION_ERROR: "
                                       r"ERROR in validate_settings: at least one of eps_abs"),
    ({"rho": -1.0}, r"OSQPException 2 .*rho must be positive"),
    ({"no_such_setting": 1}, r"OSQP setup refused: ValueError"),
])
def test_osqp_exceptions_fall_back_to_dcd_with_their_status_and_no_output(options, status,
                                                                        capfd):
    G, b, slack, n_slacks, lb = _random_qp(5)
    ref = solve_qp(G, b, slack, 1.0, n_slacks=n_slacks, lower_bounds=lb, solver="dcd",
                   tol=1e-9)
    with pytest.warns(QPFallbackWarning, match=status):
        res = solve_qp(G, b, slack, 1.0, n_slacks=n_slacks, lower_bounds=lb, solver="osqp",
                       tol=1e-9, solver_options=options)
    assert res.solver == "dcd" and "OSQP" in res.status
    assert res.primal == pytest.approx(ref.primal, rel=1e-7)
    out, err = capfd.readouterr()
    assert "ERROR" not in out and "ERROR" not in err     # OSQP's C messages were captured


def test_cvxpy_solver_exceptions_fall_back_to_dcd():
    G, b, slack, n_slacks, lb = _random_qp(5)
    with pytest.warns(QPFallbackWarning, match="CLARABEL raised TypeError"):
        res = solve_qp(G, b, slack, 1.0, n_slacks=n_slacks, lower_bounds=lb, solver="cvxpy",
                       solver_options={"solver": "CLARABEL", "no_such_setting": 1})
    assert res.solver == "dcd"


def test_backend_exception_and_failed_fallback_raise_qp_error(monkeypatch):
    import osqp

    import structpose.learners.qp as qp

    G, b, slack, n_slacks, lb = _random_qp(5)
    monkeypatch.setattr(qp, "_solve_dcd", lambda G, b, slack, n_slacks, C, lb, w0, alpha0, *a:
                        (w0, alpha0, False, "max_iter reached", 1))
    with pytest.warns(QPFallbackWarning):
        with pytest.raises(QPError, match="OSQPException 2.*'dcd' fallback stopped") as info:
            solve_qp(G, b, slack, 1.0, n_slacks=n_slacks, lower_bounds=lb, solver="osqp",
                     solver_options={"eps_abs": 0.0, "eps_rel": 0.0})
    assert info.value.solver == "osqp"
    assert info.value.status.startswith("OSQPException 2")
    assert isinstance(info.value.__cause__, osqp.OSQPException)
