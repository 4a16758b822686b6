"""Nonlinear robots: the system, the belief linearised along the nominal, its kernel, the
planners on it and the Monte Carlo of the true nonlinear SDE.

The independent references here are written out by hand for the unicycle (its Jacobians,
scipy's adaptive DOP853 for every ODE, python-control's ``lqr`` for the gains, a Joseph-form
Kalman update) and share no code with the model.
"""

import casadi as ca
import control
import numpy as np
import pytest
from _helpers import assert_same_passage
from scipy.integrate import solve_ivp

import symgbt as sg
from symgbt._linalg import care_gain, dare_gain
from symgbt.errors import (
    ArgumentError,
    ControllabilityError,
    DimensionError,
)
from symgbt.models._order import BeliefMetric
from symgbt.montecarlo import clopper_pearson_upper


# --------------------------------------------------------------------------- references
def _unicycle_jacobians(x, u):
    th, v = x[2], u[0]
    A = np.array([[0, 0, -v * np.sin(th)], [0, 0, v * np.cos(th)], [0, 0, 0.0]])
    B = np.array([[np.cos(th), 0], [np.sin(th), 0], [0, 1.0]])
    return A, B


def _reference_belief(system, start, controls, substeps, weights=None):
    """The linearised Kalman filter's expected belief on the plan's grid, by DOP853 at
    rtol 1e-12 on the nominal and covariance ODEs, with the LQR gain of each interval from
    python-control (control weight ``weights[k]``, the identity by default) and the
    Joseph-form update."""
    D = system.process_noise
    R = system.R
    x, S, L = start.mean.copy(), start.Sigma.copy(), start.Lambda.copy()
    means, Sig, Lam = [], [], []
    for k, u in enumerate(controls):
        A0, B0 = _unicycle_jacobians(x, u)
        Ru = np.eye(2) if weights is None else weights[k]
        K = np.asarray(control.lqr(A0, B0, np.eye(3), Ru)[0])

        def rhs(t, y, u=u, K=K):
            xx = y[:3]
            Sm, Lm = y[3:12].reshape(3, 3), y[12:].reshape(3, 3)
            A, B = _unicycle_jacobians(xx, u)
            F = A - B @ K
            return np.concatenate([[u[0] * np.cos(xx[2]), u[0] * np.sin(xx[2]), u[1]],
                                   (A @ Sm + Sm @ A.T + D).ravel(), (F @ Lm + Lm @ F.T).ravel()])

        ts = np.linspace(0, system.dt, substeps + 1)
        sol = solve_ivp(rhs, (0, system.dt), np.concatenate([x, S.ravel(), L.ravel()]),
                        t_eval=ts, rtol=1e-12, atol=1e-14, method="DOP853")
        Y = sol.y.T
        for j in range(substeps):
            means.append(Y[j, :3])
            Sig.append(Y[j, 3:12].reshape(3, 3))
            Lam.append(Y[j, 12:].reshape(3, 3))
        x, Sm, Lm = Y[-1, :3], Y[-1, 3:12].reshape(3, 3), Y[-1, 12:].reshape(3, 3)
        C = np.eye(3)
        Sinn = C @ Sm @ C.T + R
        Lk = Sm @ C.T @ np.linalg.inv(Sinn)
        IL = np.eye(3) - Lk @ C
        S = IL @ Sm @ IL.T + Lk @ R @ Lk.T
        L = Lm + Lk @ Sinn @ Lk.T
        if k == len(controls) - 1:
            means.append(x)
            Sig.append(S)
            Lam.append(L)
    return np.array(means), np.array(Sig), np.array(Lam)


@pytest.fixture(scope="module")
def unicycle_plan():
    problem = sg.benchmarks.problem("env1", system="unicycle")
    result = sg.plan(problem, planner="rrt", mode="ct", seed=2, max_iterations=3000)
    assert result.solved
    return problem, result


# --------------------------------------------------------------------------- the model
def test_plan_matches_an_independent_linearised_kalman_filter(unicycle_plan):
    problem, result = unicycle_plan
    plan = result.plan
    X, S, L = _reference_belief(problem.system, problem.start, plan.controls, plan.substeps)
    b = plan.belief
    assert np.abs(b.means - X).max() < 1e-6
    assert np.abs(b.Sigma - S).max() < 1e-6
    assert np.abs(b.Lambda - L).max() < 1e-6
    # the plan's gains: python-control's LQR gain of the linearisation at each start
    for k in (0, plan.n_intervals // 2, plan.n_intervals - 1):
        A, B = _unicycle_jacobians(b.means[k * plan.substeps], plan.controls[k])
        np.testing.assert_allclose(plan.gains[k], control.lqr(A, B, np.eye(3), np.eye(2))[0],
                                   atol=1e-9)


def test_kernel_matches_the_trajectory_and_a_numpy_barrier(unicycle_plan):
    problem, result = unicycle_plan
    plan = result.plan
    model = sg.models.model(problem, "ct")
    cons, c = problem.constraints, problem.quantiles
    lam = problem.barrier_rate
    m = plan.substeps
    for k in (0, 3, plan.n_intervals - 1):
        b = plan.belief[k * m]
        u = plan.controls[k]
        r = model.check(b.mean, b.Sigma, b.Lambda, u)
        assert r.valid
        # the end belief after the update equals the trajectory's (compiled against SX VM)
        for got, want in zip(r.end, (plan.belief.means[(k + 1) * m],
                                         plan.belief.Sigma[(k + 1) * m],
                                         plan.belief.Lambda[(k + 1) * m])):
            np.testing.assert_allclose(got, want, atol=1e-11)
        # h and ḣ + λh against the closed-form barrier of the constraints module on the
        # trajectory's belief, with the rates written out by hand
        sl = slice(k * m, (k + 1) * m + 1)
        X, Sg, Lg = plan.belief.means[sl].copy(), plan.belief.Sigma[sl].copy(), \
            plan.belief.Lambda[sl].copy()
        # the kernel's last grid point is the belief before the update; the plan stores the
        # one after it
        X[-1], Sg[-1], Lg[-1] = _before_update(problem, plan, k)
        K = plan.gains[k]
        Xd, Gd, Ld = [], [], []
        for x, Sm, Lm in zip(X, Sg, Lg):
            A, B = _unicycle_jacobians(x, u)
            F = A - B @ K
            Xd.append([u[0] * np.cos(x[2]), u[0] * np.sin(x[2]), u[1]])
            Lm_d = F @ Lm + Lm @ F.T
            Gd.append(A @ Sm + Sm @ A.T + problem.system.process_noise + Lm_d)
            Ld.append(Lm_d)
        parts = [cons.state_terms(X, np.array(Xd), Sg + Lg, np.array(Gd)),
                 cons.control_terms(u, K, Lg, np.array(Ld))]
        marg, sig, dmarg, dsig = (np.concatenate([p[i] for p in parts], axis=1)
                                  for i in range(4))
        h = marg - c * sig
        np.testing.assert_allclose(model._h, h, atol=1e-8)
        np.testing.assert_allclose(model._cond, dmarg - c * dsig + lam * h, atol=1e-6)


def _before_update(problem, plan, k):
    dyn = sg.NonlinearBeliefDynamics(problem.system)
    b = plan.belief[k * plan.substeps]
    X, S, L, _ = dyn.interval(b, plan.controls[k], plan.gains[k], plan.substeps, None)
    return X[-1], S[-1], L[-1]


def test_constant_control_follows_the_unicycle_arc():
    s = sg.unicycle()
    problem = sg.benchmarks.problem("env1", system="unicycle")
    model = sg.models.model(problem, "ct")
    b = problem.start
    th0 = b.mean[2]
    for v, w in ((5.0, 1.5), (2.0, -0.7), (3.0, 0.0)):
        r = model.check(b.mean, b.Sigma, b.Lambda, np.array([v, w]), keep_end=True)
        t = s.dt
        if w:
            arc = [v / w * (np.sin(th0 + w * t) - np.sin(th0)),
                   -v / w * (np.cos(th0 + w * t) - np.cos(th0))]
        else:
            arc = [v * t * np.cos(th0), v * t * np.sin(th0)]
        want = b.mean + np.array([*arc, w * t])
        np.testing.assert_allclose(r.mean, want, atol=1e-9)


def test_riccati_gain_of_the_hot_path_equals_python_control():
    rng = np.random.default_rng(3)
    for _ in range(50):
        x = np.array([0.0, 0.0, rng.uniform(-4, 4)])
        u = np.array([rng.uniform(0.05, 5), rng.uniform(-1.5, 1.5)])
        A, B = _unicycle_jacobians(x, u)
        Qx, Ru = np.diag(rng.uniform(0.5, 2, 3)), np.diag(rng.uniform(0.5, 2, 2))
        np.testing.assert_allclose(care_gain(A, B, Qx, Ru), control.lqr(A, B, Qx, Ru)[0],
                                   rtol=1e-8, atol=1e-10)
    A, B = _unicycle_jacobians(np.zeros(3), np.zeros(2))   # at rest: sideways is stuck
    assert care_gain(A, B, np.eye(3), np.eye(2)) is None


def test_nonlinear_measurement_linearised_at_the_nominal():
    def f(x, u):
        return ca.vertcat(u[0] * ca.cos(x[2]), u[0] * ca.sin(x[2]), u[1])

    def h(x):   # range and bearing to a beacon at the origin, and the heading
        return ca.vertcat(ca.sqrt(x[0] ** 2 + x[1] ** 2), ca.atan2(x[1], x[0]), x[2])

    R = np.diag([0.05, 0.002, 0.01])
    s = sg.NonlinearSystem(f, 3, 2, np.eye(3), np.diag([0.1, 0.1, 0.01]), R=R, h=h,
                           angles=(2,), u_ref=(1.0, 0.0))
    base = sg.benchmarks.problem("env1", system="unicycle")
    problem = base.replace(system=s, gain=None)
    model = sg.models.model(problem, "ct")
    b = problem.start
    u = np.array([2.0, 0.3])
    r = model.check(b.mean, b.Sigma, b.Lambda, u, keep_end=True)
    X, Sg, Lg, _ = sg.NonlinearBeliefDynamics(s).interval(b, u, model.interval_gain(b.mean, u),
                                                            problem.substeps, None)
    p = X[-1]
    r2 = p[0] ** 2 + p[1] ** 2
    C = np.array([[p[0] / np.sqrt(r2), p[1] / np.sqrt(r2), 0],
                  [-p[1] / r2, p[0] / r2, 0], [0, 0, 1.0]])
    Sinn = C @ Sg[-1] @ C.T + R
    Lk = Sg[-1] @ C.T @ np.linalg.inv(Sinn)
    IL = np.eye(3) - Lk @ C
    np.testing.assert_allclose(r.Sigma, IL @ Sg[-1] @ IL.T + Lk @ R @ Lk.T, atol=1e-10)
    np.testing.assert_allclose(r.Lambda, Lg[-1] + Lk @ Sinn @ Lk.T, atol=1e-10)
    assert s.output_angles == (2,)


# --------------------------------------------------------------------------- validation
def test_bad_dynamics_are_named():
    G, Q = np.eye(2), np.eye(2)
    with pytest.raises(ArgumentError, match="f must be written with CasADi operations") as e:
        sg.NonlinearSystem(lambda x, u: np.array([np.sin(float(x[0])), 0.0]), 2, 1, G, Q,
                           C=np.eye(2), R=np.eye(2))
    assert e.value.parameter == "f"
    with pytest.raises(DimensionError, match=r"f must return a vector of shape \(2,\)"):
        sg.NonlinearSystem(lambda x, u: x[0] * u, 2, 1, G, Q, C=np.eye(2), R=np.eye(2))
    with pytest.raises(ArgumentError, match="f must be differentiable"):
        sg.NonlinearSystem(lambda x, u: ca.vertcat(ca.sqrt(x[0]), u), 2, 1, G, Q,
                           C=np.eye(2), R=np.eye(2))
    with pytest.raises(ArgumentError, match="raised"):
        sg.NonlinearSystem(lambda x: x, 2, 1, G, Q, C=np.eye(2), R=np.eye(2))
    with pytest.raises(ArgumentError, match="C or h must be given"):
        sg.NonlinearSystem(lambda x, u: ca.vertcat(x[1], u), 2, 1, G, Q, R=np.eye(2))


def test_a_start_the_robot_cannot_steer_from_is_refused():
    s = sg.unicycle()
    at_rest = sg.NonlinearSystem(s.f, 3, 2, s.G, s.Q, C=s.C, R=s.R, angles=(2,))  # u_ref 0
    base = sg.benchmarks.problem("env1", system="unicycle")
    with pytest.raises(ControllabilityError, match="start must be where the linearisation"):
        base.replace(system=at_rest, gain=None)
    with pytest.raises(ArgumentError, match=r"gains\[1\] must be a positive number ρ for a "
                                            r"nonlinear system"):
        base.replace(gains=[1.0, np.eye(2, 3)])


def test_models_a_nonlinear_system_does_not_have_say_so(unicycle_plan):
    problem, result = unicycle_plan
    with pytest.raises(ArgumentError, match="mode must be one of"):
        sg.plan(problem, planner="rrt", mode="exact", max_iterations=5)
    with pytest.raises(ArgumentError, match="controls must be the plan to linearise about"):
        sg.models.model(problem, "ct").affine_belief(result.plan.n_intervals)
    with pytest.raises(ArgumentError, match="certified check.*constant A"):
        sg.certify(problem, result.plan)


def test_wrap_keeps_angle_differences_in_range():
    s = sg.unicycle()
    d = s.wrap(np.array([[1.0, 2.0, 3 * np.pi], [0.0, 0.0, -3.5]]))
    np.testing.assert_allclose(d[:, :2], [[1, 2], [0, 0]])
    np.testing.assert_allclose(d[:, 2], [-np.pi, -3.5 + 2 * np.pi])


# --------------------------------------------------------------------------- plans
def test_saved_plan_round_trips_and_samples_between_grid_points(unicycle_plan, tmp_path):
    problem, result = unicycle_plan
    result.save(tmp_path / "plan.json")
    back = sg.PlanResult.load(tmp_path / "plan.json")
    assert back.plan.system == problem.system
    np.testing.assert_array_equal(back.plan.gains, result.plan.gains)
    b = back.plan.belief
    m = back.plan.substeps
    # a sample half-way to the next grid point, against the reference integration
    t = b.times[5 * m + 3] + 0.5 * (b.times[1] - b.times[0])
    got = b.sample(t)
    ref = sg.NonlinearBeliefDynamics(problem.system, back.plan.gains[5]).flow(
        b[5 * m + 3], back.plan.controls[5], 0.5 * (b.times[1] - b.times[0]))
    np.testing.assert_allclose(got.mean, ref.mean, atol=1e-12)
    np.testing.assert_allclose(got.Lambda, ref.Lambda, atol=1e-12)
    assert b.times[5 * m + 3] < t < b.times[5 * m + 4]
    # and a saved problem too
    data = sg.io.problem_to_dict(problem)
    assert sg.io.problem_from_dict(data).system == problem.system


# --------------------------------------------------------------------------- Monte Carlo
def test_monte_carlo_of_a_turning_plan_matches_the_predicted_spread():
    """A plan that turns through ±π: the rollouts' position and heading spread agree with the
    linearised belief (angles wrapped), within a tolerance from the sample size."""
    problem = sg.benchmarks.problem("env1", system="unicycle").replace(obstacles=[])
    controls = np.array([[2.0, 0.6]] * 10)                # θ from π/4 to π/4 + 3 rad
    plan = sg.Plan.from_controls(problem, controls)
    assert plan.belief.means[-1, 2] > np.pi
    N = 4000
    rep = sg.montecarlo.evaluate(problem, plan, n_rollouts=N, seed=1)
    # a variance estimated from N samples has relative standard error sqrt(2/N) = 2.2 %;
    # 5 of them (11 %) bounds the noise, the rest is what linearisation leaves
    for i in (len(rep.grid_times) // 2, len(rep.grid_times) - 1):
        for comp in ([0, 1], [2]):
            C = rep.cov[i][np.ix_(comp, comp)]
            G = rep.predicted_cov[i][np.ix_(comp, comp)]
            assert np.linalg.norm(C - G) / np.linalg.norm(G) < 5 * np.sqrt(2 / N) + 0.03
    # the estimator is the robot's own EKF: its error covariance is the belief's Σ
    i = len(rep.grid_times) - 1
    S = rep.Sigma_hat[i]
    assert np.linalg.norm(S - plan.belief.Sigma[i]) / np.linalg.norm(plan.belief.Sigma[i]) \
        < 5 * np.sqrt(2 / N) + 0.03
    # the mean: within 5 standard errors of the nominal plus what curvature biases
    se = np.sqrt(np.diagonal(rep.cov[-1]) / N)
    assert np.all(np.abs(rep.mean[-1] - plan.belief.means[-1]) < 5 * se + 0.05)


def test_monte_carlo_keeps_the_chance_constraint_of_a_ct_plan(unicycle_plan):
    problem, result = unicycle_plan
    N = 1000
    rep = sg.montecarlo.evaluate(problem, result.plan, n_rollouts=N, seed=0)
    lower = rep.max_violation_probability - (
        clopper_pearson_upper(rep._state_counts.max(), N) - rep._state_counts.max() / N)
    assert rep.chance_constraint_satisfied or lower <= problem.p_safe
    assert rep.covariance_error()[-1] < 0.15
    assert rep.goal_probability > 0.85


# --------------------------------------------------------------------------- refinement
@pytest.mark.parametrize("mode", ["ct", "dt"])
def test_the_linearised_affine_belief_is_the_nominal_to_first_order(unicycle_plan, mode):
    """The affine belief of a nonlinear robot about a plan: at the plan, its means and the
    covariances it holds are the independent reference's; away from it, its error is the
    second-order remainder (halving the step quarters it)."""
    problem, result = unicycle_plan
    U = result.plan.controls[:12]
    m = result.plan.substeps
    model = sg.models.model(problem, mode)
    ab = model.affine_belief(len(U), controls=U)
    X, S, L = _reference_belief(problem.system, problem.start, U, m)
    # every dense point of every interval, row j k + i, before the update at its end
    k = len(U)
    Xab = ab.means(U)
    np.testing.assert_allclose(Xab, X[::m], atol=1e-7)
    dense = np.einsum("kgab,kb->kga", ab.dense_Phi, Xab[:-1]) + \
        np.einsum("kgab,kb->kga", ab.dense_Psi, U) + ab.dense_offset
    for i in range(k):
        np.testing.assert_allclose(dense[i], X[i * m:(i + 1) * m + 1], atol=1e-7)
    Z = ab.points(Xab, U).reshape(len(model._check_points()), k, 3)
    pts = model._check_points()
    for j, g in enumerate(pts):
        np.testing.assert_allclose(Z[j], X[np.arange(k) * m + g], atol=1e-7)
    if mode == "ct":                    # the grid's covariances, the start's after its update
        for i in range(k):
            np.testing.assert_allclose(ab.Gamma[i, :m], S[i * m:(i + 1) * m]
                                       + L[i * m:(i + 1) * m], atol=1e-7)
    else:                               # the discrete EKF's, which the DT model plans with
        b = model.trajectory(U)
        np.testing.assert_allclose(ab.Gamma[:, 0], b.Sigma[:-1] + b.Lambda[:-1], atol=1e-12)
    rng = np.random.default_rng(0)
    D = rng.standard_normal(U.shape) * [1.0, 0.2]
    errs = []
    for eps in (0.2, 0.1, 0.05):
        Ue = U + eps * D
        Xe = _reference_belief(problem.system, problem.start, Ue, m)[0][::m]
        errs.append(np.abs(ab.means(Ue) - Xe).max())
    assert errs[0] > 1e-4                  # the map is not exact away from the plan ...
    for a, b in zip(errs, errs[1:]):       # ... and its error is O(ε²)
        assert 3.0 < a / b < 5.0


def test_a_nonlinear_plan_is_refined_and_keeps_its_guarantee(unicycle_plan):
    """Sequential convex programming on the linearisation: the plan gets shorter, every
    accepted iterate passes the model's check, the refined nominal and belief are the
    independent reference's, and the true closed loop keeps the chance constraint."""
    problem, result = unicycle_plan
    ref = sg.refine(problem, result)
    assert ref.iterations >= 2 and ref.status is sg.RefineStatus.CONVERGED
    assert ref.history[0] == pytest.approx(result.plan.length())
    assert all(b < a for a, b in zip(ref.history, ref.history[1:]))
    assert ref.cost < 0.97 * ref.history[0]
    plan = ref.plan
    assert plan.length() == pytest.approx(ref.cost, rel=1e-9)
    model = sg.models.model(problem, "ct")
    b = problem.start
    assert model.follow(b.mean, b.Sigma, b.Lambda, plan.controls).failure is None
    X, S, L = _reference_belief(problem.system, problem.start, plan.controls, plan.substeps)
    np.testing.assert_allclose(plan.belief.means, X, atol=1e-6)
    np.testing.assert_allclose(plan.belief.Sigma, S, atol=1e-6)
    assert problem.goal.contains(plan.belief.means[-1, :2])
    N = 1000
    rep = sg.montecarlo.evaluate(problem, plan, n_rollouts=N, seed=0)
    lower = rep.max_violation_probability - (
        clopper_pearson_upper(rep._state_counts.max(), N) - rep._state_counts.max() / N)
    assert rep.chance_constraint_satisfied or lower <= problem.p_safe


def test_a_dt_nonlinear_plan_is_refined_under_the_dt_check():
    problem = sg.benchmarks.problem("env1", system="unicycle")
    result = sg.plan(problem, planner="rrt", mode="dt", seed=1, max_iterations=3000)
    ref = sg.refine(problem, result)
    assert ref.cost < 0.95 * ref.history[0]
    model = sg.models.model(problem, "dt")
    b = problem.start
    assert model.follow(b.mean, b.Sigma, b.Lambda, ref.plan.controls).failure is None
    assert ref.plan.mode == "dt"


def test_a_nonlinear_sensing_plan_is_refined_with_its_schedule_held():
    """Lit along the left and the top edges only: the plan keeps to the light, each program
    holds its iterate's schedule, and the model's own check (which measures where the
    refined nominal is) rejects the iterates that cut through the dark."""
    base = sg.benchmarks.problem("env1", system="unicycle")
    R = base.system.R
    problem = base.replace(sensing=sg.Sensing([sg.SensingRegion(sg.Box([0, 0], [15, 50]), R),
                                               sg.SensingRegion(sg.Box([0, 36], [50, 50]), R)]))
    result = sg.plan(problem, planner="rrt", mode="ct", seed=2, max_iterations=3000)
    ref = sg.refine(problem, result)
    assert ref.cost < 0.99 * ref.history[0] and ref.rejected >= 1
    model = sg.models.model(problem, "ct")
    b = problem.start
    run = model.follow(b.mean, b.Sigma, b.Lambda, ref.plan.controls)
    assert run.failure is None
    ends = ref.plan.belief.means[ref.plan.substeps::ref.plan.substeps, :2]
    lit = np.array([problem.sensing.sensor(p) >= 0 for p in ends])
    np.testing.assert_array_equal(ref.plan.schedule.measured, lit)


# --------------------------------------------------------------------------- robots
@pytest.mark.parametrize("robot, planner, seed", [("kinematic_car", "rrt", 1),
                                                  ("fixed_wing", "rrt", 0)])
def test_the_car_and_the_fixed_wing_reach_the_goal(robot, planner, seed):
    problem = sg.benchmarks.problem("env1", system=robot)
    result = sg.plan(problem, planner=planner, seed=seed, max_iterations=4000)
    assert result.solved
    b = result.plan.belief
    assert problem.goal_test(b.means[-1], b.Sigma[-1], b.Lambda[-1])
    if robot == "fixed_wing":
        assert problem.bounds.dim == 3 and len(problem.obstacles[0].lo) == 3


# --------------------------------------------------------------------------- DT baseline
def test_discrete_riccati_gain_equals_python_control():
    from scipy.linalg import expm

    rng = np.random.default_rng(5)
    for _ in range(30):
        x = np.array([0.0, 0.0, rng.uniform(-4, 4)])
        u = np.array([rng.uniform(0.05, 5), rng.uniform(-1.5, 1.5)])
        A, B = _unicycle_jacobians(x, u)
        M = np.zeros((5, 5))
        M[:3, :3], M[:3, 3:] = A, B
        E = expm(0.5 * M)
        F, H = E[:3, :3], E[:3, 3:]
        np.testing.assert_allclose(dare_gain(F, H, np.eye(3), np.eye(2)),
                                   control.dlqr(F, H, np.eye(3), np.eye(2))[0], rtol=1e-8,
                                   atol=1e-10)


def test_dt_plan_is_the_discrete_ekf_of_an_independent_reference():
    problem = sg.benchmarks.problem("env1", system="unicycle")
    result = sg.plan(problem, planner="rrt", mode="dt", seed=1, max_iterations=3000)
    assert result.solved and result.plan.mode == "dt"
    plan = result.plan
    s = problem.system
    D, R = s.process_noise, s.R
    b = plan.belief
    assert len(b) == plan.n_intervals + 1
    x, S, L = problem.start.mean, problem.start.Sigma, problem.start.Lambda
    for k, u in enumerate(plan.controls):
        def rhs(t, y, u=u):   # the nominal, its sensitivities and the process noise
            xx = y[:3]
            Ph, Ps, W = y[3:12].reshape(3, 3), y[12:18].reshape(3, 2), y[18:].reshape(3, 3)
            A, B = _unicycle_jacobians(xx, u)
            return np.concatenate([[u[0] * np.cos(xx[2]), u[0] * np.sin(xx[2]), u[1]],
                                   (A @ Ph).ravel(), (A @ Ps + B).ravel(),
                                   (A @ W + W @ A.T + D).ravel()])

        y0 = np.concatenate([x, np.eye(3).ravel(), np.zeros(6), np.zeros(9)])
        y = solve_ivp(rhs, (0, s.dt), y0, rtol=1e-12, atol=1e-14, method="DOP853").y[:, -1]
        F, H, W = y[3:12].reshape(3, 3), y[12:18].reshape(3, 2), y[18:].reshape(3, 3)
        K = np.asarray(control.dlqr(F, H, np.eye(3), np.eye(2))[0])
        np.testing.assert_allclose(plan.gains[k], K, atol=1e-8)
        x = y[:3]
        Sm = F @ S @ F.T + W
        Lm = (F - H @ K) @ L @ (F - H @ K).T
        Sinn = Sm + R
        Lk = Sm @ np.linalg.inv(Sinn)
        S = (np.eye(3) - Lk) @ Sm @ (np.eye(3) - Lk).T + Lk @ R @ Lk.T
        L = Lm + Lk @ Sinn @ Lk.T
        assert np.abs(b.means[k + 1] - x).max() < 1e-6
        assert np.abs(b.Sigma[k + 1] - S).max() < 1e-6
        assert np.abs(b.Lambda[k + 1] - L).max() < 1e-6
    # its Monte Carlo holds the feedback between measurements; the spread at the
    # measurement times is the discrete EKF's
    N = 2000
    rep = sg.montecarlo.evaluate(problem, plan, n_rollouts=N, seed=3)
    assert rep.mode == "dt" and len(rep.grid_times) == plan.n_intervals + 1
    assert rep.covariance_error().max() < 5 * np.sqrt(2 / N) + 0.05
    assert plan.length() > 0


def test_the_compiled_newton_gain_is_the_riccati_gain_or_declines():
    problem = sg.benchmarks.problem("env4", system="unicycle")
    model = sg.models.model(problem, "ct")
    rng = np.random.default_rng(11)
    x0, u0 = np.array([5.0, 5.0, 0.7]), np.array([2.0, 0.3])
    K0 = model.interval_gain(x0, u0)            # from the Hamiltonian: the warm start
    for _ in range(20):
        x = x0 + [0, 0, rng.uniform(-0.3, 0.3)]
        u = u0 + rng.uniform(-0.5, 0.5, 2)
        K, res, minor = model._newton(x, u, K0)
        A, B = _unicycle_jacobians(x, u)
        assert res[0, 0] <= 1e-11 and minor[0, 0] > 0
        np.testing.assert_allclose(K, control.lqr(A, B, np.eye(3), np.eye(2))[0], atol=1e-10)
    # from a gain that does not stabilise, Newton–Kleinman does not certify a solution and
    # the model falls back to the Hamiltonian
    bad = -K0
    _, res, minor = model._newton(x0, u0, bad)
    assert not (res[0, 0] <= 1e-11 and minor[0, 0] > 0)
    model._warm.clear()
    model._K_last = [bad]                      # the last gain of the (one) design
    A, B = _unicycle_jacobians(x0, u0)
    np.testing.assert_allclose(model.interval_gain(x0, u0),
                               control.lqr(A, B, np.eye(3), np.eye(2))[0], atol=1e-10)


def test_a_compiled_run_is_the_checks_one_by_one_to_the_bit():
    """An edge's intervals in one compiled call (gains designed in the loop, the
    measurement decided by the end's sensing region, the check's verdict) give the beliefs,
    failures and warm starts of the checks one by one, to the bit: with two gain designs,
    a sensor in one corner and none elsewhere, and edges from random states, where the
    Newton iterations from the last gain sometimes decline and the run hands the rest of
    the edge to the one-by-one checks."""
    from symgbt.models._base import BeliefModel
    p = sg.benchmarks.problem("env4", system="unicycle").replace(
        gains=[1.0, 10.0], sensing=sg.Sensing([sg.SensingRegion(
            sg.Box([0.0, 0.0], [25.0, 25.0]), 0.01 * np.eye(3))], outside=None))
    m = sg.models.model(p, "ct")
    b = p.start
    rng = np.random.default_rng(5)
    m.interval_gain(b.mean, np.array([2.0, 0.0]))        # a first warm start
    statuses = set()
    for _ in range(80):
        mean = np.array([*rng.uniform(2, 48, 2), rng.uniform(-np.pi, np.pi)])
        U = [rng.uniform([0.0, -1.5], [5.0, 1.5])] * int(rng.integers(1, 8))
        if rng.random() < 0.5:
            U = [rng.uniform([0.0, -1.5], [5.0, 1.5]) for _ in U]
        g = int(rng.integers(0, 2))
        warm, last = dict(m._warm), list(m._K_last)
        m._sensor = None
        fast = m.follow(mean, b.Sigma, b.Lambda, U, g)
        statuses.add((int(m._run._k.status), fast.done > 0))
        after = m._warm, m._K_last
        m._warm, m._K_last, m._sensor = warm, last, None
        m._ends = lambda *a: BeliefModel._ends(m, *a)
        slow = m.follow(mean, b.Sigma, b.Lambda, U, g)
        del m._ends
        assert_same_passage(fast, slow)
        assert after[0].keys() == m._warm.keys()
        for key, K in after[0].items():
            np.testing.assert_array_equal(K, m._warm[key])
        for K, L in zip(after[1], m._K_last):
            np.testing.assert_array_equal(K, L)
    # whole runs, failed intervals and declined gains, first in a run and later
    assert statuses == {(0, True), (1, False), (1, True), (2, False), (2, True)}, statuses


def test_the_compiled_step_and_length_are_the_symbolic_ones_to_the_bit():
    """The DT model's step and the connections' shooting (``compiled_step``) and the path
    length (``compiled_length``) are compiled C; on the same inputs they return what CasADi's
    virtual machine returns for the same expressions, to the bit."""
    from symgbt.dynamics import INTERNAL_STEPS, discrete_step
    from symgbt.models._linearised import (
        Buffered,
        compiled_length,
        compiled_step,
        length_function,
    )

    s = sg.unicycle()
    vm_step, vm_len = Buffered(discrete_step(s, 10 * INTERNAL_STEPS)), Buffered(
        length_function(s))
    step, length = compiled_step(s, 10), compiled_length(s)
    rng = np.random.default_rng(4)
    for _ in range(50):
        x, u = rng.uniform(-4, 4, 3), rng.uniform([0, -1.5], [5, 1.5])
        a = [v.copy() for v in vm_step(x, u, s.dt)]
        for p, q in zip(a, step(x, u, s.dt)):
            np.testing.assert_array_equal(p, q)
        np.testing.assert_array_equal(vm_len(x, u)[0], length(x, u)[0])


# --------------------------------------------------------------------------- the seam
def _integrator_twins(sensing):
    """The single integrator as a LinearSystem and as a NonlinearSystem ``f(x, u) = u``:
    the same SDE, sensor and problem."""
    lin = sg.single_integrator()
    nl = sg.NonlinearSystem(lambda x, u: u, 2, 2, lin.G, lin.Q, C=lin.C, R=lin.R, dt=lin.dt)
    base = sg.benchmarks.problem("env1").replace(obstacles=[], sensing=sensing)
    return base, base.replace(system=nl, gain=None)


def test_true_schedule_of_the_nonlinear_loop_is_the_linear_loop_rollout_by_rollout():
    """Each rollout's own sensor (schedule="true"): for f(x, u) = u the EKF is the Kalman
    filter, the stochastic Heun step and RK4 are exact, so the nonlinear closed loop must
    reproduce the LTI one (an independent implementation, in error coordinates) on the same
    random streams, rollout by rollout, also where rollouts cross a sensing boundary. The
    one difference is Heun's trapezoid on the continuous feedback's control, O(h²) globally:
    T h² |K|² |d| / 12 ≈ 5e-5 for T = 4 s, h = Δt/40, |K| ≈ 1, |d| ≈ 1."""
    lit = sg.Sensing([sg.SensingRegion(sg.Box([0, 0], [25, 50]), 0.1 * np.eye(2))])
    lin_p, nl_p = _integrator_twins(lit)
    controls = np.tile([6.74, 6.74], (8, 1))     # x(t_6) = 25.22: by the boundary x = 25
    lin_plan = sg.Plan.from_controls(lin_p, controls)
    nl_plan = sg.Plan.from_controls(nl_p, controls)
    np.testing.assert_array_equal(lin_plan.measured, nl_plan.measured)
    assert not nl_plan.measured[5:].any() and nl_plan.measured[:5].all()
    N = 2000
    reps = {}
    for name, p, plan in (("lin", lin_p, lin_plan), ("nl", nl_p, nl_plan)):
        for schedule in ("plan", "true"):
            reps[name, schedule] = sg.montecarlo.evaluate(p, plan, n_rollouts=N, seed=4,
                                                          schedule=schedule, n_samples=N)
    for schedule in ("plan", "true"):
        a, b = reps["lin", schedule], reps["nl", schedule]
        assert a.schedule == b.schedule == schedule
        np.testing.assert_allclose(b.samples, a.samples, atol=3e-4)
        np.testing.assert_allclose(b.Sigma_hat, a.Sigma_hat, rtol=1e-3, atol=1e-6)
        np.testing.assert_allclose(b.cov, a.cov, rtol=1e-3, atol=1e-6)
        assert abs(b.goal_probability - a.goal_probability) <= 2 / N
    # rollouts lit at t_6 measured there by the true schedule and not by the plan's: the
    # spread of the estimate's error shrinks there
    k6 = 6 * nl_plan.substeps
    lit_at_6 = (reps["nl", "true"].samples[:, 6 * 40, 0] <= 25).mean()
    assert 0.01 < lit_at_6 < 0.99
    assert np.trace(reps["nl", "true"].Sigma_hat[k6]) < np.trace(reps["nl", "plan"].Sigma_hat[k6])


def test_a_nonlinear_problem_that_can_never_be_solved_says_so():
    """A control set too tight for the feedback's spread, a goal smaller than the spread:
    refused by the model's screen at the start's linearisation, by the parameter, as the
    status of the plan."""
    p = sg.benchmarks.problem("env1", system="unicycle")
    for mode in ("ct", "dt"):
        sg.models.model(p, mode).check_feasible()       # the suite's problem passes
    tight = p.replace(control_bounds=sg.Box([-0.01, -0.01], [0.01, 0.01]))
    with pytest.raises(sg.errors.InfeasibleControlError, match="control_bounds must leave"):
        sg.models.model(tight, "ct").check_feasible()
    r = sg.plan(tight, "rrt", "ct", seed=0, max_iterations=20)
    assert r.status is sg.PlanStatus.INVALID_START and "control_bounds" in r.message
    small = p.replace(goal=sg.Box([44, 44], [44.1, 44.1]))
    with pytest.raises(sg.errors.InvalidGoalError) as exc:
        sg.models.model(small, "dt").check_feasible()
    assert exc.value.parameter == "goal"
    assert sg.plan(small, "rrt", "ct", seed=0, max_iterations=20).status \
        is sg.PlanStatus.INVALID_GOAL


def test_no_stabilising_gain_is_its_own_reason():
    """At v = 0 the unicycle's linearisation cannot be stabilised (the heading's direction
    of travel is not controllable): the check says "no_gain", not a control face."""
    p = sg.benchmarks.problem("env1", system="unicycle")
    b = p.start
    for mode in ("ct", "dt"):
        m = sg.models.model(p, mode)
        r = m.check(b.mean, b.Sigma, b.Lambda, np.array([0.0, 0.3]))
        assert not r.valid and r.reason == "no_gain" and r.kind == "no_gain" and r.end is None
        assert "no_gain" in m.rejection_kinds
        assert m.check(b.mean, b.Sigma, b.Lambda, np.array([3.0, 0.3])).valid
    res = sg.plan(p, "rrt", "ct", seed=0, max_iterations=200)
    assert set(res.stats["rejected"]) == {"obstacle", "workspace", "control", "no_gain"}


def test_a_choice_of_lqr_weights_per_edge():
    """CheckSettings(gains=[ρ1, ρ2]) for a nonlinear robot: the planner draws one design
    (control weight ρ Ru) per edge; the plan's belief and gains are those of an independent
    linearised Kalman filter (DOP853, python-control's lqr) with each interval's weight, the
    model says which design each interval used, and its Monte Carlo keeps the constraint."""
    p = sg.benchmarks.problem("env4", system="unicycle").replace(gains=[1.0, 10.0])
    assert sg.models.model(p, "ct").n_gains == 2
    r = sg.plan(p, "rrt", "ct", seed=0, max_iterations=3000)
    assert r.solved
    plan = r.plan
    model, index = sg.models.plan_model(p, plan)
    assert set(index.tolist()) == {0, 1}          # both designs are used
    weights = [(1.0, 10.0)[g] * np.eye(2) for g in index]
    X, S, L = _reference_belief(p.system, p.start, plan.controls, plan.substeps, weights)
    np.testing.assert_allclose(plan.belief.means, X, atol=1e-6)
    np.testing.assert_allclose(plan.belief.Sigma, S, atol=1e-6)
    np.testing.assert_allclose(plan.belief.Lambda, L, atol=1e-6)
    m = plan.substeps
    for k in (0, int(np.argmax(index == 1)), int(np.argmax(index == 0))):
        A0, B0 = _unicycle_jacobians(plan.belief.means[k * m], plan.controls[k])
        K = np.asarray(control.lqr(A0, B0, np.eye(3), weights[k])[0])
        np.testing.assert_allclose(plan.gains[k], K, atol=1e-8)
    rep = sg.montecarlo.evaluate(p, plan, n_rollouts=1000, seed=0)
    lower = rep.max_violation_probability - (
        clopper_pearson_upper(rep._state_counts.max(), 1000) - rep._state_counts.max() / 1000)
    assert rep.chance_constraint_satisfied or lower <= p.p_safe
    with pytest.raises(ArgumentError, match=r"gains\[0\] must be a positive number"):
        sg.benchmarks.problem("env1", system="unicycle").replace(gains=[np.eye(2, 3)])
    dt = sg.plan(p, "rrt", "dt", seed=0, max_iterations=3000)
    assert dt.solved and len(np.unique(dt.plan.gains, axis=0)) > 1


@pytest.mark.parametrize("mode", ["ct", "dt"])
def test_rrbt_for_a_nonlinear_robot(mode):
    """RRBT on the unicycle: its graph's edges are exact connections (every edge's controls
    bring its source vertex's mean to its target's, checked by an independent DOP853
    integration of the unicycle at rtol 1e-12), the plan follows its vertices, and its Monte
    Carlo of the true SDE with the robot's EKF keeps the chance constraint."""
    from symgbt.planners import FirstSolution, IterationLimit

    p = sg.benchmarks.problem("env1", system="unicycle")
    algo = sg.RRBT()
    r = sg.plan(p, algo, mode, seed=0, stop=FirstSolution() | IterationLimit(1500),
                time_limit=None)
    assert r.solved
    g = algo.graph_

    def exact(x, controls):
        for u in controls:
            sol = solve_ivp(lambda t, y, u=u: [u[0] * np.cos(y[2]), u[0] * np.sin(y[2]), u[1]],
                            (0, p.system.dt), x, rtol=1e-12, atol=1e-12, method="DOP853")
            x = sol.y[:, -1]
        return x

    connected = [e for e in g.edges if len(e[2]) and not np.allclose(
        g.means[e[0]], g.means[e[1]])]
    assert len(connected) > 20
    for src, dst, controls, _ in connected[::5]:
        np.testing.assert_allclose(exact(g.means[src], controls), g.means[dst], atol=1e-7)
    rep = sg.montecarlo.evaluate(p, r.plan, n_rollouts=1000, seed=0)
    lower = rep.max_violation_probability - (
        clopper_pearson_upper(rep._state_counts.max(), 1000) - rep._state_counts.max() / 1000)
    assert rep.chance_constraint_satisfied or lower <= p.p_safe
    assert rep.goal_probability > 0.8


def test_the_heading_metric_adds_the_turn_toward_the_sample():
    # a node at the origin facing +x, another beside it facing +y; samples ahead of each
    metric = BeliefMetric([0, 1], np.zeros((2, 2)), heading=(2, 3.0))
    keys = np.array([[0.0, 0.0], [0.0, 0.0]])
    means = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, np.pi / 2]])
    d = np.sqrt(metric.adjust(np.array([25.0, 25.0]), keys, means, np.array([0.0, 5.0])))
    np.testing.assert_allclose(d, [5.0 + 3.0 * np.pi / 2, 5.0])       # turn a quarter, none
    behind = np.sqrt(metric.adjust(np.array([4.0]), keys[:1], means[:1], np.array([-2.0, 0.0])))
    np.testing.assert_allclose(behind, [2.0 + 3.0 * np.pi])           # behind: half a turn
    plain = BeliefMetric([0, 1], np.zeros((2, 2)))
    assert plain.adjust(np.array([25.0]), keys[:1], means[:1], np.array([0.0, 5.0]))[0] == 25.0


def test_the_turning_radius_of_the_metric_is_the_steering_box_s():
    p = sg.benchmarks.problem("env4", system="unicycle")
    m = sg.models.model(p)
    lo, hi = m.steering_box
    assert 0 < hi[1] < 1.5 and hi[0] <= 5.0                       # U tightened by the spread
    i, rho = m.metric(p.sample_indices, np.zeros((2, 2))).heading
    assert i == 2
    np.testing.assert_allclose(rho, hi[0] / max(abs(lo[1]), abs(hi[1])))   # v / ω at full speed
    car = sg.models.model(sg.benchmarks.problem("env4", system="kinematic_car"))
    lo, hi = car.steering_box
    phi = max(abs(lo[1]), abs(hi[1]))
    np.testing.assert_allclose(car.metric(p.sample_indices, np.zeros((2, 2))).heading[1],
                               2.0 / np.tan(phi))                  # L / tan φ: the car's radius
    lti = sg.models.model(sg.benchmarks.problem("env4"))
    assert lti.metric(p.sample_indices, np.zeros((2, 2))).heading is None
