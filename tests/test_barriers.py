import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.special import erfinv, ndtr

import symgbt as sg
from symgbt import barriers as B
from symgbt.errors import ProbabilityError


def test_quantile_is_the_papers_erfinv():
    for d in (1e-6, 0.01, 0.1 / 19, 0.3):
        # erfinv(1 − 2δ) loses ~eps/δ to the cancellation; the library uses −Φ⁻¹(δ).
        assert B.risk_quantile(d) == pytest.approx(np.sqrt(2) * erfinv(1 - 2 * d), rel=1e-8)
        assert B.quantile_risk(B.risk_quantile(d)) == pytest.approx(d, rel=1e-10)


@pytest.mark.parametrize("bad", [0.0, 1.0, -0.1, 1.5])
def test_bad_risk(bad):
    with pytest.raises(ProbabilityError, match=f"delta must lie in the open interval \\(0, 1\\); "
                                               f"got {bad!r}"):
        B.risk_quantile(bad)
    with pytest.raises(ProbabilityError, match="p_safe must lie in the open interval"):
        B.uniform_risk(bad, 10)
    with pytest.raises(ProbabilityError, match="p_safe must lie in the open interval"):
        B.allocate_risk([0.01], bad)


def test_barrier_sign_matches_the_gaussian_probability():
    r = np.random.default_rng(0)
    for _ in range(100):
        mean = r.uniform(-3, 3, 2)
        A = r.normal(size=(2, 2))
        cov = A @ A.T + 0.01 * np.eye(2)
        a, g, d = r.normal(size=2), r.normal(), r.uniform(0.001, 0.4)
        p_safe_side = ndtr((a @ mean - g) / np.sqrt(a @ cov @ a))
        h = B.state_barrier(mean, cov, a, g, d)
        assert (h >= 0) == (p_safe_side >= 1 - d)


@settings(max_examples=50, deadline=None)
@given(st.floats(1e-6, 0.49), st.floats(1e-6, 0.49), st.integers(0, 1000))
def test_h_decreases_as_delta_decreases(d1, d2, seed):
    r = np.random.default_rng(seed)
    mean, a = r.normal(size=3), r.normal(size=3)
    A = r.normal(size=(3, 3))
    cov = A @ A.T
    lo, hi = sorted((d1, d2))
    assert B.state_barrier(mean, cov, a, 0.3, lo) <= B.state_barrier(mean, cov, a, 0.3, hi) + 1e-12


def _terms(dyn, b, u, kind, normal, offset):
    """(margin, sigma, dmargin, dsigma) of the kernel's symbolic barrier functions at ``b``."""
    state, control = B.barrier_functions(dyn.system.n_states, dyn.system.n_controls)
    xd, Sd, Ld = dyn.derivative(b, u)
    bdot = np.concatenate([xd, Sd.ravel(order="F"), Ld.ravel(order="F")])
    if kind == "state":
        out = state(b.mean, b.Sigma, b.Lambda, bdot, normal, offset)
    else:
        out = control(b.mean, b.Sigma, b.Lambda, bdot, u, dyn.K, normal, offset)
    return [float(v) for v in out]


def test_hdot_by_ad_matches_finite_differences_along_the_flow():
    s = sg.double_integrator()
    dyn = sg.BeliefDynamics(s)
    r = np.random.default_rng(1)
    A = r.normal(size=(4, 4))
    b = sg.GaussianBelief([5, 5, 1.0, -0.5], 0.1 * np.eye(4) + 0.01 * A @ A.T, 0.05 * np.eye(4))
    u = np.array([0.7, -1.2])
    eps, c = 1e-5, B.risk_quantile(0.01)
    for a, g in (([1.0, 0.3, 0.0, 0.0], 2.0), ([0.0, 0.0, -1.0, 0.0], -10.0)):
        m, sig, dm, ds = _terms(dyn, b, u, "state", a, g)
        h, hd = m - c * sig, dm - c * ds
        bp, bm = dyn.flow(b, u, eps), dyn.flow(b, u, 0.0)
        fd = (B.state_barrier(bp.mean, bp.total_cov, a, g, 0.01)
              - B.state_barrier(bm.mean, bm.total_cov, a, g, 0.01)) / eps
        assert h == pytest.approx(B.state_barrier(b.mean, b.total_cov, a, g, 0.01), rel=1e-12)
        assert hd == pytest.approx(fd, rel=1e-4, abs=1e-6)
    # Control face: h_u changes through Λ only.
    beta, eta = np.array([-1.0, 0.0]), -10.0
    m, sig, dm, ds = _terms(dyn, b, u, "control", beta, eta)
    assert dm == 0.0
    fd = (B.control_barrier(u, dyn.K, dyn.flow(b, u, eps).Lambda, beta, eta, 0.01)
          - B.control_barrier(u, dyn.K, b.Lambda, beta, eta, 0.01)) / eps
    assert dm - c * ds == pytest.approx(fd, rel=1e-4)
    assert m - c * sig == pytest.approx(B.control_barrier(u, dyn.K, b.Lambda, beta, eta, 0.01),
                                        rel=1e-12)


def test_zero_spread_gives_zero_derivative_not_nan():
    dyn = sg.BeliefDynamics(sg.double_integrator())
    b = sg.GaussianBelief([5, 5, 0, 0], 0.1 * np.eye(4))  # Λ = 0
    m, sig, dm, ds = _terms(dyn, b, np.array([1.0, 0.0]), "control", [-1.0, 0.0], -10.0)
    assert m == pytest.approx(9.0) and sig == 0.0 and dm == 0.0 and ds == 0.0


def test_capacity_is_where_the_constraints_become_active():
    r = np.random.default_rng(2)
    m, s = r.uniform(0.5, 5, 50), r.uniform(0.1, 2, 50)
    dm, ds = r.normal(size=50), r.normal(size=50)
    lam = 3.0
    cap = B.capacity(m, s, dm, ds, lam)
    for i in range(50):
        c = cap[i]
        if abs(c) >= B.BIG:
            continue
        h, cond = m[i] - c * s[i], dm[i] - c * ds[i] + lam * (m[i] - c * s[i])
        # At the capacity both hold and one of them is active.
        assert h >= -1e-9 and cond >= -1e-9
        assert min(abs(h), abs(cond)) < 1e-9
        # A slightly larger quantile breaks one.
        c2 = c + 1e-6
        assert (m[i] - c2 * s[i] < 0) or (dm[i] - c2 * ds[i] + lam * (m[i] - c2 * s[i]) < 0)
    dense = B.capacity(m, s, dm, ds, lam, check="dense")
    np.testing.assert_allclose(dense, m / s)
    np.testing.assert_allclose(B.required_risk(m, s, dm, ds, lam), ndtr(-cap))


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(0, 0.02), min_size=1, max_size=12), st.floats(0.05, 0.5))
def test_water_filling_is_the_optimum_of_the_convex_program(needs, p_safe):
    alloc = B.allocate_risk(needs, p_safe)
    prog = B.RiskAllocationProgram(len(needs))
    ref = prog.solve(needs, p_safe)
    assert alloc.feasible == ref.feasible
    if not alloc.feasible:
        return
    w, d = np.asarray(needs), alloc.deltas
    # Certificate (KKT of max Σ log δ s.t. δ ≥ w, Σ δ ≤ P): the budget is used, every
    # constraint above its need sits at one level ν, and every one at its need has w ≥ ν.
    assert d.sum() == pytest.approx(p_safe, rel=1e-9)
    assert np.all(d >= w - 1e-15)
    free = d > w
    if free.any():
        nu = d[free]
        np.testing.assert_allclose(nu, nu[0], rtol=1e-12)
        assert np.all(w[~free] >= nu[0] * (1 - 1e-9))
    # The solver's answer is feasible up to its tolerance, so it is no better than the
    # optimum, and equal to it when the solver reports an accurate optimum. (Clarabel's answer
    # may exceed the budget by its feasibility tolerance, ~1e-9, which moves Σ log δ by up to
    # ~1e-9 · Σ 1/δ_j.)
    slack = 1e-8 * np.sum(1.0 / d)
    assert np.sum(np.log(d)) >= np.sum(np.log(ref.deltas)) - slack
    if prog.problem.status == "optimal":
        assert np.sum(np.log(d)) == pytest.approx(np.sum(np.log(ref.deltas)), abs=slack)
        np.testing.assert_allclose(d, ref.deltas, atol=1e-4 * p_safe)


def test_infeasible_allocation():
    alloc = B.allocate_risk([0.06, 0.06], 0.1)
    assert not alloc.feasible and alloc.total_need == pytest.approx(0.12)
    assert not B.RiskAllocationProgram(2).solve([0.06, 0.06], 0.1).feasible
    assert B.uniform_risk(0.1, 19) == pytest.approx(0.1 / 19)
