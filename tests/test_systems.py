import numpy as np
import pytest
from scipy.linalg import solve_continuous_are, solve_discrete_are

import symgbt as sg
from symgbt.errors import (
    ControllabilityError,
    CovarianceError,
    DimensionError,
    NonFiniteError,
    ObservabilityError,
)


def test_suite_systems_match_design():
    si = sg.single_integrator()
    assert si.n_states == 2 and si.position == (0, 1) and si.dt == 0.5
    np.testing.assert_array_equal(si.A, 0)
    np.testing.assert_allclose(si.Q, 0.1 * np.eye(2))
    np.testing.assert_allclose(si.R, 0.1 * np.eye(2))
    di = sg.double_integrator()
    assert di.n_states == 4 and di.velocity == (2, 3)
    np.testing.assert_array_equal(di.G, np.vstack([np.zeros((2, 2)), np.eye(2)]))
    np.testing.assert_array_equal(di.A[:2, 2:], np.eye(2))
    assert sg.double_integrator(dim=3).n_states == 6


def test_lqr_gain_solves_the_riccati_equation():
    s = sg.double_integrator()
    K = sg.lqr_gain(s, Qx=np.diag([2.0, 1.0, 1.0, 0.5]), Ru=3 * np.eye(2))
    P = solve_continuous_are(s.A, s.B, np.diag([2.0, 1.0, 1.0, 0.5]), 3 * np.eye(2))
    np.testing.assert_allclose(K, np.linalg.solve(3 * np.eye(2), s.B.T @ P), atol=1e-9)
    assert np.all(np.linalg.eigvals(s.A - s.B @ K).real < 0)


def test_dlqr_gain_solves_the_discrete_riccati_equation():
    s = sg.double_integrator()
    F, H, _ = s.discretize()
    P = solve_discrete_are(F, H, np.eye(4), np.eye(2))
    Kd = np.linalg.solve(np.eye(2) + H.T @ P @ H, H.T @ P @ F)
    np.testing.assert_allclose(sg.dlqr_gain(s), Kd, atol=1e-9)


def test_discretize_is_exact_for_the_double_integrator():
    s = sg.double_integrator()
    F, H, Qd = s.discretize(0.5)
    t = 0.5
    np.testing.assert_allclose(F[:2, 2:], t * np.eye(2), atol=1e-14)
    np.testing.assert_allclose(H[:2], 0.5 * t**2 * np.eye(2), atol=1e-14)
    # Van Loan for G = [0; I], Q = q I: [[t^3/3, t^2/2], [t^2/2, t]] q.
    np.testing.assert_allclose(Qd[0, 0], 0.1 * t**3 / 3, rtol=1e-12)
    np.testing.assert_allclose(Qd[0, 2], 0.1 * t**2 / 2, rtol=1e-12)
    np.testing.assert_allclose(Qd[2, 2], 0.1 * t, rtol=1e-12)


def _args(**over):
    s = sg.double_integrator()
    kw = dict(A=s.A, B=s.B, G=s.G, Q=s.Q, C=s.C, R=s.R, dt=s.dt, position=(0, 1))
    kw.update(over)
    return kw


@pytest.mark.parametrize(
    "over, err, match",
    [
        (dict(A=np.zeros((4, 3))), DimensionError,
         r"A must be a non-empty square matrix; got shape \(4, 3\)"),
        (dict(B=np.zeros((3, 2))), DimensionError,
         r"B must have shape \(4, n\); got shape \(3, 2\)"),
        (dict(Q=np.eye(3)), DimensionError, r"Q must be symmetric positive semi-definite with "
                                              r"shape \(2, 2\); got shape \(3, 3\)"),
        (dict(Q=np.array([[0.1, 0.05], [0.0, 0.1]])), CovarianceError, "Q must be symmetric"),
        (dict(Q=np.diag([0.1, -0.1])), CovarianceError,
         "Q must be symmetric positive semi-definite; got smallest eigenvalue -0.1"),
        (dict(R=np.diag([0.1, 0.1, 0.1, 0.0])), CovarianceError,
         "R must be symmetric positive definite"),
        (dict(dt=0.0), ValueError, "dt must be a positive finite number; got 0.0"),
        (dict(dt=-1), ValueError, "dt must be a positive finite number"),
        (dict(A=np.full((4, 4), np.nan)), NonFiniteError, "A must be finite; got NaN"),
        (dict(C=np.array([[np.inf, 0, 0, 0]])), NonFiniteError, "C must be finite; got inf"),
        (dict(position=(0, 4)), DimensionError, r"position must hold distinct state indices"),
        (dict(B=np.array([[0, 0], [0, 0], [1, 0], [1, 0]])), ControllabilityError,
         r"\(A, B\) must be controllable; got a controllability matrix of rank 2"),
        (dict(C=np.array([[0, 0, 1, 0], [0, 0, 0, 1]]), R=0.1 * np.eye(2)), ObservabilityError,
         r"\(A, C\) must be observable; got an observability matrix of rank 2"),
    ],
)
def test_bad_system_input(over, err, match):
    with pytest.raises(err, match=match):
        sg.LinearSystem(**_args(**over))


def test_bad_gain_weights():
    s = sg.single_integrator()
    with pytest.raises(CovarianceError, match="Ru must be symmetric positive definite"):
        sg.lqr_gain(s, Ru=np.zeros((2, 2)))
    with pytest.raises(DimensionError, match=r"Qx must be symmetric positive semi-definite with "
                                             r"shape \(2, 2\)"):
        sg.lqr_gain(s, Qx=np.eye(3))
    with pytest.raises(TypeError, match="system must be a LinearSystem"):
        sg.lqr_gain("not a system")


def test_round_trip_dict():
    s = sg.double_integrator()
    assert sg.LinearSystem.from_dict(s.to_dict()) == s
