"""The certified check and certificates: soundness against an independent exact flow, the
kernel against its numpy twin, plans certified (or not) end to end."""

import json

import _exact
import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from scipy.optimize import minimize_scalar
from scipy.special import ndtr
from scipy.stats import multivariate_normal

import symgbt as sg
from symgbt.barriers import certified_bounds, chord_lower
from symgbt.cli import main
from symgbt.dynamics import kalman_update
from symgbt.errors import ArgumentError, ArgumentTypeError, InfeasibleStartError
from symgbt.models import BeliefModel, ContinuousLTI, model

SAMPLES = 10_000          # exact samples per interval for the true minimum


# --------------------------------------------------------------------------- bounds
@settings(max_examples=60)
@given(st.floats(0.1, 20.0), st.floats(0, 2 * np.pi), st.floats(0.01, 2.0), st.floats(-3, 3))
def test_chord_bound_is_below_the_minimum(omega, phase, length, slope):
    tau = np.linspace(0.0, length, 2001)
    f = np.sin(omega * tau + phase) + slope * tau            # f'' <= omega² everywhere
    bound = chord_lower(f[0], f[-1], omega ** 2, length)
    assert bound <= f.min() + 1e-12


def test_chord_bound_is_exact_for_a_symmetric_parabola():
    a, L, f0 = 3.0, 0.8, 1.5
    tau = np.linspace(0, L, 1001)
    f = f0 + a * tau * (tau - L)                              # f'' = 2a, minimum at L/2
    assert chord_lower(f0, f0, 2 * a, L) == pytest.approx(f.min(), abs=1e-12)
    assert chord_lower(f0, f0 - 1.0, -1.0, L) == f0 - 1.0     # concave: the smaller end


def test_certified_bounds_of_constant_terms_are_exact():
    low, cap = certified_bounds(np.array(2.0), np.array(2.0), 0.0, np.array(0.25),
                                np.array(0.25), 0.0, 0.0, 0.0, 0.0, 1.5, 0.3)
    assert low == pytest.approx(2.0 - 1.5 * 0.5)
    assert cap == pytest.approx(4.0)


def test_the_update_leaves_the_total_covariance_unchanged(rng):
    """Both sides of a measurement: Σ⁺ + Λ⁺ = Σ⁻ + Λ⁻ (so a state constraint's h does not
    jump, and the next interval's first sub-interval covers the instant after it)."""
    for _ in range(20):
        n, p = rng.integers(2, 5), rng.integers(1, 4)
        M = rng.normal(size=(n, n))
        S, L = M @ M.T + 0.1 * np.eye(n), 0.3 * np.eye(n)
        C = rng.normal(size=(p, n))
        R = np.diag(rng.uniform(0.05, 1.0, p))
        Sp, Lp = kalman_update(C, R, S, L)
        np.testing.assert_allclose(Sp + Lp, S + L, atol=1e-12 * np.abs(S).max())


# --------------------------------------------------------------------------- soundness
def _random_problem(rng, n, n_u, substeps, dt):
    """A random controllable, observable LTI system with obstacles near a random interval's
    path; returns the problem, the interval's start belief and control."""
    A = rng.normal(scale=0.6 / dt, size=(n, n)) / np.sqrt(n)
    B = rng.normal(size=(n, n_u))
    G = np.eye(n)
    Q = np.diag(rng.uniform(0.01, 0.2, n))
    C = np.eye(n) if rng.random() < 0.5 else rng.normal(size=(2, n))
    R = np.diag(rng.uniform(0.02, 0.3, C.shape[0]))
    system = sg.LinearSystem(A, B, G, Q, C, R, dt)
    mean = np.concatenate([rng.uniform(-5, 5, 2), rng.normal(size=n - 2)])
    M1, M2 = rng.normal(size=(n, n)), rng.normal(size=(n, n))
    Sigma = 0.02 * np.eye(n) + 0.05 * M1 @ M1.T
    Lambda = rng.uniform(0, 0.1) * M2 @ M2.T
    u = rng.uniform(-2, 2, n_u)
    X, G_, _, _ = _exact.interval(system, np.zeros((n_u, n)), True, mean, Sigma, Lambda, u,
                                  64)
    # boxes touching the path at random clearances, a triangle beside it
    obstacles = []
    for k in rng.choice(65, size=2, replace=False):
        p = X[k, :2]
        d = rng.normal(size=2)
        d /= np.linalg.norm(d)
        half = rng.uniform(0.3, 1.5, 2)
        sig = np.sqrt(np.max(np.linalg.eigvalsh(G_[k][:2, :2])))
        centre = p + d * (np.abs(d) @ half + rng.uniform(0.2, 4.0) * sig)
        obstacles.append(sg.Box(centre - half, centre + half))
    c = X[rng.integers(65), :2] + rng.normal(scale=3, size=2)
    obstacles.append(sg.Polytope([[-1, 0], [0, -1], [1, 1]], [-c[0], -c[1], c.sum() + 2.0]))
    ulim = np.abs(u).max() + rng.uniform(0.5, 4.0)
    problem = sg.Problem(system, sg.GaussianBelief(mean, Sigma, Lambda), obstacles,
                         goal=sg.Box([80, 80], [90, 90]), bounds=sg.Box([-100, -100], [100, 100]),
                         control_bounds=sg.Box(-ulim * np.ones(n_u), ulim * np.ones(n_u)),
                         p_safe=float(rng.uniform(0.01, 0.2)),
                         settings=sg.CheckSettings(substeps=substeps, check="certified"))
    return problem, (mean, Sigma, Lambda), u


def _fixed_h(problem, gain, held, belief, u, alpha, gamma, c, j, tau):
    x, G, U = _exact.at(problem.system, gain, held, *belief, u, tau)
    if j < problem.constraints.n_state:
        return _exact.halfspace_h(alpha, gamma, c, x, G)
    beta, eta = problem.constraints.beta[j - problem.constraints.n_state], \
        problem.constraints.eta[j - problem.constraints.n_state]
    return _exact.halfspace_h(beta, eta - beta @ u, c, np.zeros_like(u), U)


@settings(max_examples=24, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, 2 ** 31 - 1), st.sampled_from([1, 2, 5, 10]), st.sampled_from(["ct", "dt"]),
       st.sampled_from([(2, 1), (2, 2), (3, 1), (4, 2)]))
def test_certified_bounds_are_sound(seed, substeps, mode, dims):
    """The certified lower bound is never above the true minimum of ``h`` (the bound's
    half-space held fixed) over its sub-interval, found by 10⁴ exact samples of the interval
    and a local minimisation around the lowest; and where every bound of a constraint is
    non-negative, its exact Gaussian probability never exceeds its risk."""
    rng = np.random.default_rng(seed)
    try:
        problem, belief, u = _random_problem(rng, *dims, substeps, float(rng.uniform(0.2, 1.0)))
        mdl = model(problem, mode)
    except (InfeasibleStartError, sg.errors.ControllabilityError,
            sg.errors.ObservabilityError, sg.errors.InfeasibleControlError):
        assume(False)
    held, gain = mode == "dt", mdl.gain
    cons, c = problem.constraints, problem.quantiles
    out = mdl.certify_interval(*belief, u)
    assert out.lower.shape == (substeps, cons.n_constraints)
    X, G, U, taus = _exact.interval(problem.system, gain, held, *belief, u, SAMPLES)
    per = SAMPLES // substeps
    delta = problem.p_safe / cons.n_constraints
    for i in range(substeps):
        seg = slice(i * per, (i + 1) * per + 1)
        alpha, gamma, inside, _ = cons.state_halfspaces(0.5 * (X[i * per] + X[(i + 1) * per])
                                                        [None])
        for j in range(cons.n_constraints):
            if j < cons.n_state:
                if inside[0, j]:
                    continue              # the bound is then the (negative) inside margin
                a, g = alpha[0, j], gamma[0, j]
                h = _exact.halfspace_h_along(a, g, c[j], X[seg], G[seg])
            else:
                a = g = None
                b, e = cons.beta[j - cons.n_state], cons.eta[j - cons.n_state]
                h = _exact.halfspace_h_along(b, e - b @ u, c[j],
                                             np.zeros((len(U[seg]), len(u))), U[seg])
            w = int(np.argmin(h))
            t0, t1 = taus[seg][max(w - 1, 0)], taus[seg][min(w + 1, len(h) - 1)]
            true_min = h[w]
            if t1 > t0:
                def fixed(t, a=a, g=g, j=j):
                    return _fixed_h(problem, gain, held, belief, u, a, g, c[j], j, t)

                res = minimize_scalar(fixed, bounds=(t0, t1), method="bounded",
                                      options={"xatol": 1e-10})
                true_min = min(true_min, res.fun)
            assert out.lower[i, j] <= true_min + 1e-9 * max(1.0, abs(true_min)), (i, j)
    # accepted constraints keep their exact probability (boxes exactly, half-spaces by Φ)
    ok = (out.lower >= 0).all(axis=0)
    for j in np.flatnonzero(ok[: cons.n_boxes]):
        lo, hi = cons.box_lo[j], cons.box_hi[j]
        for k in np.linspace(0, SAMPLES, 41).astype(int):
            mvn = multivariate_normal(X[k, :2], G[k][:2, :2], allow_singular=True)
            assert mvn.cdf(hi, lower_limit=lo) <= delta * (1 + 1e-3) + 1e-7
    for j in np.flatnonzero(ok):
        if j < cons.n_boxes + len(cons.polytopes):
            continue
        if j < cons.n_state:
            a, g = cons.alpha[j - cons.n_boxes - len(cons.polytopes)], \
                cons.gamma[j - cons.n_boxes - len(cons.polytopes)]
            p = _exact.halfspace_risk_along(a, g, X, G)
        else:
            b, e = cons.beta[j - cons.n_state], cons.eta[j - cons.n_state]
            p = _exact.halfspace_risk_along(b, e - b @ u, np.zeros((len(U), len(u))), U)
        assert max(p) <= delta * (1 + 1e-9)


# --------------------------------------------------------------------------- kernel
@pytest.mark.parametrize("system", ["single_integrator", "double_integrator"])
@pytest.mark.parametrize("risk", ["uniform", "tight"])
def test_certified_kernel_matches_numpy_reference(system, risk, rng):
    p = sg.benchmarks.problem("env4", system=system).replace(check="certified", risk=risk)
    p = p.replace(obstacles=p.obstacles + [sg.Polytope([[1, 0], [0, 1], [-1, -1]],
                                                       [30, 48, -70])])
    m = model(p, "ct")
    assert m.kernel.backend == "jit"
    n = p.system.n_states
    for _ in range(25):
        mean = np.zeros(n)
        mean[:2] = rng.uniform(2, 48, 2)
        mean[2:] = rng.uniform(-5, 5, n - 2)
        M = rng.normal(size=(n, n))
        S, L = 0.05 * np.eye(n) + 0.05 * M @ M.T, rng.uniform(0, 0.2) * np.eye(n)
        u = rng.uniform(-9, 9, 2)
        out = m.kernel(mean, S, L, u).copy()
        ref = m.certify_interval(mean, S, L, u)
        assert out.condition is None and out.h.shape == ref.lower.shape
        finite = np.abs(ref.lower) < 1e29
        np.testing.assert_allclose(out.h[finite], ref.lower[finite], atol=1e-10)
        if risk == "tight":
            np.testing.assert_allclose(out.risk, ref.risk, atol=1e-12)


def test_certified_check_refuses_negative_quantiles():
    p = sg.benchmarks.problem("env1").replace(check="certified")
    m = model(p, "ct")
    with pytest.raises(ArgumentError) as err:
        m.kernel.set_quantiles(-np.ones(p.n_constraints))
    assert err.value.parameter == "quantiles"


def test_models_without_a_certificate_refuse_the_certified_check():
    class Uncertified(ContinuousLTI):
        capabilities = ContinuousLTI.capabilities - {"certify"}
        mode = "uncertified"

    p = sg.benchmarks.problem("env1")
    with pytest.raises(ArgumentError) as err:
        Uncertified(p.replace(check="certified"))
    assert err.value.parameter == "check"
    with pytest.raises(ArgumentError, match="has none"):
        BeliefModel.certify_interval(Uncertified(p), p.start.mean, p.start.Sigma,
                                     p.start.Lambda, np.zeros(2))


# --------------------------------------------------------------------------- coarse grid
def test_dense_check_misses_a_corner_that_the_certificate_catches():
    """m = 1: the path cuts a box between the grid points. The dense check sees only the
    two ends and accepts; the exact h is negative in between; the certificate rejects."""
    box = sg.Box([4.0, -3.0], [6.0, 0.3])
    base = sg.benchmarks.problem("env1")
    start = sg.GaussianBelief([-5.0, 0.0], 0.01 * np.eye(2))
    p = sg.Problem(base.system, start, [box], sg.Box([40, 40], [45, 45]),
                   sg.Box([-20, -20], [50, 50]), sg.Box([-30, -30], [30, 30]), 0.1,
                   settings=sg.CheckSettings(substeps=1))
    x0, S0, L0 = np.array([0.0, 0.0]), 0.01 * np.eye(2), 0.005 * np.eye(2)
    u = np.array([20.0, 0.0])                          # 10 units in one interval of 0.5 s
    dense = model(p.replace(check="dense"), "ct")
    assert dense.check(x0, S0, L0, u).valid            # the grid points are clear
    X, G, _, _ = _exact.interval(p.system, dense.gain, False, x0, S0, L0, u, 1000)
    inside = (X[:, 0] > 4) & (X[:, 0] < 6) & (X[:, 1] < 0.3) & (X[:, 1] > -3)
    assert inside.any()                                # ... but the mean crosses the box
    cert = model(p.replace(check="certified"), "ct")
    assert cert.check(x0, S0, L0, u).index == 0        # rejected, for the box
    assert cert.certify_interval(x0, S0, L0, u).lower[0, 0] < 0


@pytest.mark.parametrize("substeps, env, system", [
    (1, "env4", "double_integrator"), (1, "env6", "single_integrator"),
    (2, "env5", "double_integrator"), (2, "env2", "single_integrator"),
    (2, "env1", "double_integrator")])
def test_certified_plans_keep_their_risk_on_a_grid_100_times_finer(substeps, env, system):
    """Suite plans made with check="certified" at a coarse grid: at every instant of a grid
    100× finer each constraint's exact probability (of its own separating half-space) stays
    within its risk, so their sum within P_safe."""
    p = sg.benchmarks.problem(env, system=system).replace(check="certified",
                                                          substeps=substeps)
    res = sg.plan(p, "rrt", "ct", seed=1, time_limit=30)
    assert res.solved, (system, env)
    plan = res.plan
    cons, delta = p.constraints, p.p_safe / p.n_constraints
    mdl = model(p, "ct")
    b = p.start
    x, S, L = b.mean, b.Sigma, b.Lambda
    for u in plan.controls:
        X, G, U, _ = _exact.interval(p.system, plan.gain, False, x, S, L, u,
                                     100 * substeps)
        alpha, gamma, inside, _ = cons.state_halfspaces(X)
        assert not inside.any()
        m_ = np.einsum("Nkn,Nn->Nk", alpha, X) - gamma
        s_ = np.sqrt(np.einsum("Nkn,Nnm,Nkm->Nk", alpha, G, alpha))
        mu = cons.beta @ u - cons.eta
        su = np.sqrt(np.einsum("kn,Nnm,km->Nk", cons.beta, U, cons.beta))
        with np.errstate(divide="ignore"):     # no spread yet at the start
            risk = ndtr(-np.concatenate([m_ / s_, mu / su], axis=1))
        # a box's probability is below its half-space's; where that is not enough,
        # the exact probability of the box
        for t, j in np.argwhere(risk[:, : cons.n_boxes] > delta):
            mvn = multivariate_normal(X[t, :2], G[t][:2, :2])
            risk[t, j] = mvn.cdf(cons.box_hi[j], lower_limit=cons.box_lo[j])
        assert risk.max() <= delta * (1 + 1e-3) + 1e-7, (system, env)
        assert risk.sum(axis=1).max() <= p.p_safe * (1 + 1e-3)
        x, S, L = mdl.end_belief(x, S, L, u)


# --------------------------------------------------------------------------- certify
@pytest.fixture(scope="module")
def env4_plans():
    p = sg.benchmarks.problem("env4")
    return p, {mode: sg.plan(p.replace(check="certified") if mode == "ct" else p, "rrt", mode,
                             seed=0, time_limit=30).plan for mode in ("ct", "dt")}


def test_a_plan_of_the_certified_check_is_certified(env4_plans):
    p, plans = env4_plans
    cert = sg.certify(p, plans["ct"])
    assert cert.valid and cert.failure is None
    k, M = plans["ct"].n_intervals, p.n_constraints
    assert cert.lower.shape == (k, M) and cert.bounds.shape == (k, p.substeps, M)
    assert (cert.lower >= 0).all()
    np.testing.assert_array_equal(cert.lower, cert.bounds.min(axis=1))
    assert cert.margin == cert.lower.min()
    # the planner's compiled check accepted every interval of it, from the same bounds
    m = model(p.replace(check="certified"), "ct")
    b = p.start
    x, S, L = b.mean, b.Sigma, b.Lambda
    for u in plans["ct"].controls:
        r = m.check(x, S, L, u)
        assert r.valid
        np.testing.assert_allclose(r.mean, m.end_belief(x, S, L, u)[0], atol=1e-10)
        x, S, L = r.end
    assert "CERTIFIED" in cert.summary()


def test_a_dt_plan_fails_between_measurements(env4_plans):
    p, plans = env4_plans
    cert = sg.certify(p, plans["dt"])
    assert not cert.valid
    f = cert.failure
    assert f.real and f.exact < 0 and f.bound <= f.exact + 1e-9
    assert f.start <= f.time <= f.end
    assert cert.lower[f.interval, f.constraint] < 0
    assert (cert.lower[: f.interval] >= 0).all()        # the first failing interval
    assert "NOT CERTIFIED" in cert.summary() and f.name in cert.summary()
    json.dumps(cert.to_dict())


def test_certify_a_loaded_plan(env4_plans, tmp_path):
    p, plans = env4_plans
    res = sg.plan(p, "rrt", "dt", seed=0, time_limit=30)
    path = tmp_path / "plan.json"
    res.save(path)
    loaded = sg.PlanResult.load(path)
    a, b = sg.certify(p, res.plan), sg.certify(loaded.problem, loaded.plan)
    np.testing.assert_array_equal(a.lower, b.lower)
    finer = sg.certify(p, res.plan, substeps=20)
    assert finer.bounds.shape[1] == 20


def test_certify_refuses_bad_input(env4_plans):
    p, plans = env4_plans
    with pytest.raises(ArgumentTypeError) as err:
        sg.certify(p, "plan.json")
    assert err.value.parameter == "plan"
    with pytest.raises(ArgumentTypeError):
        sg.certify("env4", plans["ct"])
    with pytest.raises(ArgumentError) as err:
        sg.certify(p, plans["ct"], substeps=0)
    assert err.value.parameter == "substeps"
    other = sg.benchmarks.problem("env4", system="double_integrator")
    with pytest.raises(ArgumentError, match="another system"):
        sg.certify(other, plans["ct"])


def test_certificate_figure_and_command(env4_plans, tmp_path, capsys):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    p, plans = env4_plans
    cert = sg.certify(p, plans["dt"])
    fig, ax = plt.subplots()
    arts = cert.plot(ax=ax)
    assert arts
    fig.savefig(tmp_path / "c.png")
    plt.close(fig)
    assert (tmp_path / "c.png").stat().st_size > 10_000
    res = sg.plan(p, "rrt", "dt", seed=0, time_limit=30)
    res.save(tmp_path / "plan.json")
    assert main(["certify", str(tmp_path / "plan.json")]) == 1
    assert "NOT CERTIFIED" in capsys.readouterr().out
    data = json.loads((tmp_path / "certificate.json").read_text())
    assert data["valid"] is False and data["failure"]["real"] is True
    assert (tmp_path / "certificate.png").stat().st_size > 10_000
