import numpy as np
import pytest
from _helpers import assert_same_passage
from _risk import box_probability

import symgbt as sg
from symgbt.barriers import control_barrier, state_barrier
from symgbt.geometry import closest_point_halfspace, lift_halfspace
from symgbt.kernels import interval_reference
from symgbt.models import model


def reference_verdict(problem, out, check):
    """-1 or the first violated column, from a numpy IntervalOutput."""
    bad = out.h < 0
    if check == "barrier":
        bad = bad | (out.condition < 0)
    if not bad.any():
        return -1
    i = int(np.argmax(bad.any(axis=1)))
    return int(np.argmax(bad[i]))


def near_obstacle_intervals(problem, count, rng):
    """Intervals starting around the obstacles, half of them heading into one."""
    n, m = problem.system.n_states, problem.system.n_controls
    out = []
    for _ in range(count):
        o = problem.obstacles[rng.integers(len(problem.obstacles))]
        p = rng.uniform(o.lo - 4, o.hi + 4)
        mean = np.zeros(n)
        mean[:2] = np.clip(p, 1, 49)
        if n == 4:
            mean[2:] = rng.uniform(-3, 3, 2)
        S = 0.1 * np.eye(n)
        L = rng.uniform(0.0, 0.2) * np.eye(n)
        out.append((mean, S, L, rng.uniform(-9, 9, m)))
    return out


@pytest.mark.parametrize("system", sg.benchmarks.SYSTEMS)
@pytest.mark.parametrize("check", ["barrier", "dense"])
def test_ct_checker_agrees_with_the_numpy_reference(system, check, rng):
    p = sg.benchmarks.problem("env4", system=system).replace(check=check)
    chk = model(p, "ct")
    dyn = sg.BeliefDynamics(p.system, p.gain)
    verdicts = []
    for mean, S, L, u in near_obstacle_intervals(p, 150, rng):
        ref = interval_reference(dyn, p.constraints, p.quantiles, mean, S, L, u,
                                 substeps=p.substeps, barrier_rate=p.barrier_rate, check=check)
        r = chk.check(mean, S, L, u, keep_end=True)
        v = r.index
        assert v == reference_verdict(p, ref, check)
        assert r.valid == (v == -1) and (r.name is None if r.valid else
                                         r.name == p.constraint_names[v])
        np.testing.assert_allclose(r.mean, ref.mean, atol=1e-10)
        np.testing.assert_allclose(r.Sigma, ref.Sigma, atol=1e-10)
        verdicts.append(v)
    kinds = {chk.kinds[v] for v in verdicts if v >= 0}
    assert -1 in verdicts and "obstacle" in kinds  # both outcomes were exercised


def test_barrier_check_is_stricter_than_dense(rng):
    p = sg.benchmarks.problem("env4")
    barrier, dense = model(p, "ct"), model(p.replace(check="dense"), "ct")
    n_strict = 0
    for mean, S, L, u in near_obstacle_intervals(p, 200, rng):
        vb, vd = barrier.check(mean, S, L, u).index, dense.check(mean, S, L, u).index
        if vb == -1:
            assert vd == -1
        n_strict += vb >= 0 and vd == -1
    assert n_strict > 0


def test_tight_risk_accepts_what_uniform_accepts(rng):
    p = sg.benchmarks.problem("env4")
    uni, tight = model(p, "ct"), model(p.replace(risk="tight"), "ct")
    for mean, S, L, u in near_obstacle_intervals(p, 200, rng):
        if uni.check(mean, S, L, u).valid:
            assert tight.check(mean, S, L, u).valid
            assert tight.kernel._result.risk.max() <= p.p_safe


@pytest.mark.parametrize("system", sg.benchmarks.SYSTEMS)
def test_dt_checker_is_the_dt_model_at_measurement_times(system, rng):
    p = sg.benchmarks.problem("env4", system=system)
    chk = model(p, "dt")
    dtm = chk.dynamics
    np.testing.assert_allclose(dtm.K, sg.dlqr_gain(p.system))
    delta = p.p_safe / p.n_constraints
    pos, n = list(p.system.position), p.system.n_states
    Hn, gn = p.control_bounds.unit_faces
    seen = set()
    for mean, S, L, u in near_obstacle_intervals(p, 120, rng):
        b = sg.GaussianBelief(mean, S, L)
        S_prior, post = dtm.step(b, u)
        r = chk.check(mean, S, L, u, keep_end=True)
        v = r.index
        np.testing.assert_allclose(r.mean, post.mean, atol=1e-10)
        np.testing.assert_allclose(r.Sigma, post.Sigma, atol=1e-10)
        np.testing.assert_allclose(r.Lambda, post.Lambda, atol=1e-10)
        # Independent evaluation: obstacles and keep-ins at t_k and t_{k+1} (Γ continuous),
        # control faces with K_d Λ⁺ K_dᵀ at t_k.
        hs = []
        for x, G in ((mean, S + L), (post.mean, post.Sigma + post.Lambda)):
            row = []
            for o in p.obstacles:
                a, g = lift_halfspace(closest_point_halfspace(o, x[pos]), pos, n)
                row.append(state_barrier(x, G, a, g, delta))
            for a, g in zip(p.constraints.alpha, p.constraints.gamma):
                row.append(state_barrier(x, G, a, g, delta))
            hs.append(row)
        hu = [control_barrier(u, dtm.K, L, -Hn[j], -gn[j], delta) for j in range(len(gn))]
        ok = min(hs[0] + hs[1] + hu) >= 0
        assert (v == -1) == ok
        seen.add(ok)
    assert seen == {True, False}


def test_dt_misses_a_wall_crossed_between_measurements():
    # A thin wall crossed within one interval at full speed: the mean is clear of it at both
    # measurement times, so only the continuous-time check sees the collision.
    p = sg.Problem(sg.single_integrator(), sg.GaussianBelief([12.0, 25.0], 0.1 * np.eye(2)),
                   [sg.Box([14.5, 20.0], [15.0, 30.0])], sg.Box([42, 42], [48, 48]),
                   sg.Box([0, 0], [50, 50]), sg.Box([-10, -10], [10, 10]), 0.1)
    b, u = p.start, np.array([10.0, 0.0])
    ct, dt = model(p, "ct"), model(p, "dt")
    assert dt.check(b.mean, b.Sigma, b.Lambda, u).valid
    r = ct.check(b.mean, b.Sigma, b.Lambda, u)
    assert r.reason == "constraint" and r.kind == "obstacle" == ct.kinds[r.index]


def test_goal_test_bounds_the_exact_probability(rng):
    p = sg.benchmarks.problem("env1")
    goal = p.goal_test
    passed = 0
    for _ in range(60):
        mean = rng.uniform(41, 49, 2)
        S = rng.uniform(0.02, 1.0) * np.eye(2)
        outside = 1.0 - box_probability(mean, S, p.goal.lo, p.goal.hi)
        bound = goal.risk(mean, S, np.zeros((2, 2)))
        assert bound >= outside - 1e-9
        if goal(mean, S, np.zeros((2, 2))):
            passed += 1
            assert outside <= p.p_safe
    assert 0 < passed < 60
    assert goal(np.array([45.0, 45.0]), 0.1 * np.eye(2), np.zeros((2, 2)))
    assert not goal(np.array([41.9, 45.0]), 1e-6 * np.eye(2), np.zeros((2, 2)))
    assert goal.distance(np.array([40.0, 45.0])) == pytest.approx(2.0)


def test_the_factory_rejects_an_unknown_mode():
    with pytest.raises(sg.errors.ArgumentError, match=r"mode must be one of \('ct', 'dt'\)"):
        model(sg.benchmarks.problem("env1"), "hybrid")


# --------------------------------------------------------------------------- steady state
@pytest.mark.parametrize("mode", ["ct", "dt"])
@pytest.mark.parametrize("system", sg.benchmarks.SYSTEMS)
def test_steady_state_solves_the_discrete_lyapunov_equation(mode, system):
    """At steady state Λ⁺ = Φ_cl Λ⁺ Φ_clᵀ + L S Lᵀ over one interval (Φ_cl = e^{(A−BK)Δt}
    for the continuous gain, F − H K_d for the discrete one), with the steady Kalman gain
    from the discrete Riccati equation."""
    from scipy.linalg import expm, solve_discrete_are, solve_discrete_lyapunov

    p = sg.benchmarks.problem("env1", system=system)
    m = model(p, mode)
    s = p.system
    F, H, Qd = s.discretize()
    # steady prior covariance of the Kalman filter (the filtering DARE), then its gain
    P = solve_discrete_are(F.T, s.C.T, Qd, s.R)
    S = s.C @ P @ s.C.T + s.R
    L = np.linalg.solve(S, s.C @ P).T
    K = m.gain
    Fcl = expm((s.A - s.B @ K) * s.dt) if mode == "ct" else F - H @ K
    lam = solve_discrete_lyapunov(Fcl, L @ S @ L.T)
    ss = m.steady_state()
    np.testing.assert_allclose(ss["Lambda"][0], lam, rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(ss["Sigma"][-1], P, rtol=1e-8, atol=1e-12)   # prior
    np.testing.assert_allclose(ss["Gamma_meas"], ss["Sigma"][0] + ss["Lambda"][0], atol=1e-12)


def test_feasibility_checks_belong_to_the_model():
    p = sg.Problem(sg.double_integrator(), sg.GaussianBelief([5, 5, 0, 0], 0.1 * np.eye(4)),
                   [], sg.Box([42, 42], [48, 48]), sg.Box([0, 0], [50, 50]),
                   sg.Box([-1, -1], [1, 1]), 0.1, velocity_bounds=sg.Box([-10, -10], [10, 10]))
    for mode, gain in (("ct", "continuous"), ("dt", "discrete")):
        with pytest.raises(sg.errors.InfeasibleControlError,
                           match=f"with the {gain} LQR gain the steady-state control") as exc:
            model(p, mode).check_feasible()
        assert exc.value.parameter == "control_bounds"
    with pytest.raises(sg.errors.InfeasibleControlError, match="with the given gain"):
        model(p, "ct", gain=p.gain).check_feasible()
    model(p.replace(control_bounds=sg.Box([-10, -10], [10, 10])), "dt").check_feasible()


def H_half(s):
    """Ψ(Δt/2) = ∫₀^{Δt/2} e^{As} ds B, by the block exponential."""
    from scipy.linalg import expm
    n, m = s.B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = s.A, s.B
    return expm(M * s.dt / 2)[:n, n:]


def test_the_models_closed_loop_is_the_one_it_checks():
    """CT feedback: d(t) = e^{(A−BK)t} d0 on the fine grid; DT: (Φ(τ) − Ψ(τ)K_d) d_k, held u."""
    from scipy.linalg import expm

    p = sg.benchmarks.problem("env1", system="double_integrator")
    d0 = np.random.default_rng(0).normal(size=(5, 4))
    U = np.array([[1.0, 2.0]])
    for mode in ("ct", "dt"):
        m = model(p, mode)
        loop = m.closed_loop(sg.Plan.from_model(m, U), 20)
        fb = loop.controller
        assert fb.held == m.can("held_feedback")
        fb.begin(0, d0)
        D, us = fb.interval(d0, 20)          # every fine step of the interval at once
        assert D.shape == (20, 5, 4)
        d = D[-1]
        s = p.system
        if mode == "ct":
            want = d0 @ expm((s.A - s.B @ m.gain) * s.dt).T
            assert not fb.held
        else:
            F, H, _ = s.discretize()
            want = d0 @ (F - H @ m.gain).T
            assert fb.held and us.shape == (1, 5, 2)       # one control, held
            np.testing.assert_allclose(us[0], U[0] - d0 @ m.gain.T)
            np.testing.assert_allclose(D[9], d0 @ (expm(s.A * s.dt / 2)
                                                   - H_half(s) @ m.gain).T, atol=1e-12)
        np.testing.assert_allclose(d, want, rtol=1e-10, atol=1e-12)
        if mode == "ct":                          # the controls follow the deviations
            np.testing.assert_allclose(us, U[0] - D @ m.gain.T, rtol=1e-12)


def test_the_steering_box_is_tightened_by_the_transient_spread():
    """The feedback's control spread peaks just after the first update, above its steady
    value; the steering control toward a far sample is clipped at U tightened by that peak."""
    from symgbt.models._steering import control_spread

    p = sg.benchmarks.problem("env1", control_limit=1.0)
    m = model(p, "ct")
    steady = control_spread(p.control_bounds, m.gain, m.steady_state()["Lambda"])
    peak = control_spread(p.control_bounds, m.gain,
                          m.steady_state(start=p.start)["Lambda_transient"])
    assert np.all(peak > 1.05 * steady)
    c = p.quantiles[~p.state_columns]
    steer = m.steering(max_steps=5)
    cands = np.zeros((1, 2))            # no random candidates, one row for the steering control
    u = steer(p.start.mean, np.array([49.0, 49.0]), 1, cands, 0, True)
    np.testing.assert_allclose(u, p.control_bounds.hi - (c * peak)[:2], rtol=1e-12)
    u = steer(p.start.mean, np.array([0.0, 0.0]), 1, cands, 0, True)
    np.testing.assert_allclose(u, p.control_bounds.lo + (c * peak)[2:], rtol=1e-12)


def test_the_steady_state_is_remembered_by_content_and_shared_read_only():
    from symgbt.models import lti

    p = sg.benchmarks.problem("env4", system="double_integrator")
    m1, m2 = sg.models.model(p, "ct"), sg.models.model(p, "ct")
    lti._STEADY.clear()
    a = m1.steady_state()
    b = m2.steady_state()                            # another model, the same content
    assert b["Lambda"] is a["Lambda"] and not a["Lambda"].flags.writeable
    lti._STEADY.clear()
    c = m2.steady_state()                            # computed afresh: the same numbers
    for k in a:
        np.testing.assert_array_equal(a[k], c[k])
    d = m2.steady_state(R=2.0 * p.system.R)          # another sensor: another entry
    assert not np.array_equal(d["Sigma"], c["Sigma"])


def test_a_run_decides_its_measurements_as_each_interval_would(rng):
    # the LTI model's follow decides every interval's sensor at once from the nominal ends:
    # the same beliefs and failures as deciding them interval by interval
    from symgbt.models._base import BeliefModel
    p = sg.benchmarks.problem("gbt-narrow")
    assert p.sensing is not None
    m = model(p, "ct")
    b = p.start
    runs = reached = 0
    for _ in range(60):
        mean = b.mean.copy()
        mean[:2] = rng.uniform(5, 95, 2)
        U = [rng.uniform(-2, 2, 2)] * int(rng.integers(1, 12))
        if rng.random() < 0.5:
            U = [rng.uniform(-2, 2, 2) for _ in U]
        fast = m.follow(mean, b.Sigma, b.Lambda, U)
        m._run_check = lambda *a: BeliefModel._run_check(m, *a)
        slow = m.follow(mean, b.Sigma, b.Lambda, U)
        del m._run_check
        assert_same_passage(fast, slow)
        runs += 1
        reached += fast.done == len(U)
    assert 0 < reached < runs                  # whole runs and stopped ones both exercised


@pytest.mark.parametrize("d", [1, 2, 3])
def test_the_loewner_order_matches_the_eigenvalues(d, rng):
    from symgbt.models._order import _extreme_eigenvalues, loewner_orders
    A = rng.normal(size=(200, d, d))
    D = A + np.swapaxes(A, 1, 2)
    lo, hi = _extreme_eigenvalues(D)
    ev = np.linalg.eigvalsh(D)
    np.testing.assert_allclose(lo, ev[:, 0], atol=1e-12)
    np.testing.assert_allclose(hi, ev[:, -1], atol=1e-12)
    # ordered pairs: C + PSD ⪰ C, C − PSD ⪯ C, and an indefinite difference neither way
    C = np.eye(d) * 2.0
    B = rng.normal(size=(d, d))
    P = B @ B.T + 0.1 * np.eye(d)
    J = np.diag([1.0] + [-1.0] * (d - 1)) if d > 1 else None
    covs = np.array([C + P, C - 0.5 * P / np.linalg.eigvalsh(P).max()] +
                    ([C + 0.5 * J] if J is not None else []))
    over, under = loewner_orders(covs, C, 1e-9)
    assert over[0] and not under[0] and under[1] and not over[1]
    if d > 1:
        assert not over[2] and not under[2]


def _dark_two_gains():
    """two_gains with a sensor on its left only (no measurement elsewhere): the kernel's
    structure is two_gains' own, so its lanes are compiled once for both."""
    p = sg.benchmarks.two_gains()
    return p.replace(sensing=sg.Sensing([sg.SensingRegion(sg.Box([0.0, 0.0], [12.0, 20.0]),
                                                          0.01 * np.eye(2))], outside=None))


@pytest.mark.parametrize("make", [sg.benchmarks.two_gains, _dark_two_gains])
def test_follow_many_is_follow_run_by_run(make, rng):
    # runs from one belief side by side in the kernel's lanes: every passage (beliefs to the
    # bit, the failed constraint) is follow's, with two gains, measured everywhere or
    # through a sensor and the dark
    p = make()
    mdl = model(p, "ct")
    assert mdl._lanes_ok()
    lo, hi = p.control_bounds.lo, p.control_bounds.hi
    failed = count = 0
    for mean in ([5.0, 10.0], [10.0, 15.0], [14.0, 6.0]):
        b = sg.GaussianBelief(mean, p.start.Sigma, 0.1 * p.start.Sigma)
        runs = [rng.uniform(lo, hi, size=(rng.integers(1, 25), 2)) * rng.uniform(0.02, 0.5)
                for _ in range(11)]
        gains = rng.integers(0, mdl.n_gains, size=len(runs))
        many = mdl.follow_many(b.mean, b.Sigma, b.Lambda, runs, gains)
        count += len(runs)
        for U, g, a in zip(runs, gains, many):
            one = mdl.follow(b.mean, b.Sigma, b.Lambda, U, int(g))
            assert len(a.beliefs) == len(one.beliefs)
            for x, y in zip(a.beliefs, one.beliefs):
                for u, v in zip(x, y):
                    np.testing.assert_array_equal(u, v)
            assert (a.failure is None) == (one.failure is None)
            if one.failure is not None:
                failed += 1
                assert (a.failure.kind, a.failure.index) == (one.failure.kind,
                                                             one.failure.index)
    assert 0 < failed < count, (failed, count)
