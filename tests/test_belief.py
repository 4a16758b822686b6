import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import symgbt as sg
from symgbt.errors import CovarianceError, DimensionError, NonFiniteError


def test_belief_defaults_and_total_cov():
    b = sg.GaussianBelief([1.0, 2.0], 0.1 * np.eye(2))
    np.testing.assert_array_equal(b.Lambda, 0)
    np.testing.assert_allclose(b.total_cov, 0.1 * np.eye(2))


@pytest.mark.parametrize(
    "args, err, match",
    [
        (([0, 0], np.eye(3)), DimensionError,
         r"Sigma must be symmetric positive semi-definite with shape \(2, 2\); got shape \(3, 3\)"),
        (([0, 0], [[1, 0.5], [0, 1]]), CovarianceError, "Sigma must be symmetric"),
        (([0, 0], [[1, 0], [0, -1]]), CovarianceError,
         "Sigma must be symmetric positive semi-definite; got smallest eigenvalue -1"),
        (([0, np.nan], np.eye(2)), NonFiniteError, r"mean must be finite; got NaN at index \(1,\)"),
        (([0, 0], np.eye(2), [[np.inf, 0], [0, 1]]), NonFiniteError, "Lambda must be finite"),
        (([[0, 0]], np.eye(2)), DimensionError, "mean must be a 1-D array"),
    ],
)
def test_bad_belief_input(args, err, match):
    with pytest.raises(err, match=match):
        sg.GaussianBelief(*args)


def test_wasserstein_commuting_covariances_closed_form():
    a, b = np.array([1.0, 4.0, 0.5]), np.array([2.0, 1.0, 0.5])
    m1, m2 = np.array([0.0, 1.0, 2.0]), np.array([1.0, -1.0, 2.0])
    # Rotate both by the same orthogonal matrix: they still commute.
    Qr, _ = np.linalg.qr(np.random.default_rng(0).normal(size=(3, 3)))
    c1, c2 = Qr @ np.diag(a) @ Qr.T, Qr @ np.diag(b) @ Qr.T
    expect = np.sqrt(np.sum((m1 - m2) ** 2) + np.sum((np.sqrt(a) - np.sqrt(b)) ** 2))
    assert sg.wasserstein2(m1, c1, m2, c2) == pytest.approx(expect, rel=1e-10)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10_000))
def test_wasserstein_is_a_metric(seed):
    r = np.random.default_rng(seed)
    pts = []
    for _ in range(3):
        L = r.normal(size=(3, 3))
        pts.append((r.normal(size=3), L @ L.T + 1e-3 * np.eye(3)))
    d = lambda i, j: sg.wasserstein2(*pts[i], *pts[j])  # noqa: E731
    assert d(0, 0) == pytest.approx(0.0, abs=1e-5)  # sqrt of rounding in the trace
    assert d(0, 1) == pytest.approx(d(1, 0), rel=1e-8, abs=1e-10)
    assert d(0, 2) <= d(0, 1) + d(1, 2) + 1e-8


def test_sample_is_exact_between_grid_points():
    s = sg.double_integrator()
    dyn = sg.BeliefDynamics(s)
    b0 = sg.GaussianBelief([5, 5, 0, 0], 0.1 * np.eye(4))
    U = np.array([[1.0, 0.5], [-2.0, 1.0], [0.0, 3.0]])
    coarse = dyn.propagate(b0, U, substeps=4)
    fine = dyn.propagate(b0, U, substeps=20)
    for i in (3, 7, 26, 45, 59):  # off the coarse grid
        t = fine.times[i]
        got = coarse.sample(t)
        np.testing.assert_allclose(got.mean, fine.means[i], atol=1e-12)
        np.testing.assert_allclose(got.Sigma, fine.Sigma[i], atol=1e-12)
        np.testing.assert_allclose(got.Lambda, fine.Lambda[i], atol=1e-12)
    # On a measurement time: the belief after the update.
    np.testing.assert_allclose(coarse.sample(0.5).Sigma, fine.Sigma[20], atol=1e-12)
    with pytest.raises(ValueError, match=r"t must lie in \[0.0, 1.5\]; got 2.0"):
        coarse.sample(2.0)


def test_a_computed_belief_is_the_constructors_without_its_checks_but_finiteness():
    rng = np.random.default_rng(3)
    a = rng.normal(size=(3, 3))
    S, L, x = a @ a.T + 1e-3 * np.eye(3), 0.1 * np.eye(3), rng.normal(size=3)
    S[0, 1] += 1e-15            # an asymmetry below the tolerance: symmetrised alike
    b, c = sg.GaussianBelief(x, S, L), sg.GaussianBelief.computed(x, S, L)
    for u, v in ((b.mean, c.mean), (b.Sigma, c.Sigma), (b.Lambda, c.Lambda)):
        np.testing.assert_array_equal(u, v)
    S[2, 2] = np.nan
    with pytest.raises(sg.errors.NonFiniteError):
        sg.GaussianBelief.computed(x, S, L)


def test_the_bures_distance_of_2x2_covariances_in_closed_form(rng):
    # the closed form for 2 × 2 against the square roots of the general formula
    from symgbt._linalg import sqrt_psd
    from symgbt.belief import bures2
    A = rng.normal(size=(50, 2, 2))
    B = rng.normal(size=(50, 2, 2))
    C1 = A @ np.swapaxes(A, 1, 2) + 0.01 * np.eye(2)
    C2 = B @ np.swapaxes(B, 1, 2)
    C2[0] = np.diag([1.0, 0.0])                    # singular: the root of a PSD matrix
    r2 = sqrt_psd(C2)
    X = r2 @ C1 @ r2
    want = np.trace(C1, axis1=1, axis2=2) + np.trace(C2, axis1=1, axis2=2) - 2 * np.trace(
        sqrt_psd(X), axis1=1, axis2=2)
    np.testing.assert_allclose(bures2(C1, C2), np.maximum(want, 0.0), atol=1e-10)
    assert bures2(C1[0], C1[0]) < 1e-12 and bures2(C1[0], C1[0]) >= 0.0
    # batched against one covariance (SST's witnesses)
    np.testing.assert_allclose(bures2(C1, C2[3]), [bures2(c, C2[3]) for c in C1], atol=1e-12)
