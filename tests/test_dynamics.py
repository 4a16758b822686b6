import numpy as np
import pytest
from _helpers import triple_integrator
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp
from scipy.linalg import expm, solve_discrete_are

import symgbt as sg
from symgbt.errors import DimensionError


def _ode(dyn, u):
    s = dyn.system
    n = s.n_states

    def f(t, y):
        x, S, L = y[:n], y[n:n + n * n].reshape(n, n), y[n + n * n:].reshape(n, n)
        xd = s.A @ x + s.B @ u
        Sd = s.A @ S + S @ s.A.T + s.process_noise
        Ld = dyn.A_cl @ L + L @ dyn.A_cl.T
        return np.concatenate([xd, Sd.ravel(), Ld.ravel()])

    return f


@pytest.mark.parametrize("make", [sg.double_integrator, triple_integrator])
def test_propagation_matches_the_odes_and_jumps(make):
    s = make()
    dyn = sg.BeliefDynamics(s)
    n = s.n_states
    b0 = sg.GaussianBelief(np.arange(n, dtype=float), 0.2 * np.eye(n), 0.05 * np.eye(n))
    U = np.random.default_rng(1).uniform(-1, 1, size=(3, s.n_controls))
    traj = dyn.propagate(b0, U, substeps=5)
    y = np.concatenate([b0.mean, b0.Sigma.ravel(), b0.Lambda.ravel()])
    for k in range(3):
        sol = solve_ivp(_ode(dyn, U[k]), (0, s.dt), y, rtol=1e-11, atol=1e-12,
                        t_eval=np.linspace(0, s.dt, 6), method="DOP853")
        for j in range(5):  # grid points inside the interval (before the next update)
            i = 5 * k + j
            yj = sol.y[:, j]
            np.testing.assert_allclose(traj.means[i], yj[:n], atol=1e-8)
            np.testing.assert_allclose(traj.Sigma[i], yj[n:n + n * n].reshape(n, n), atol=1e-8)
            np.testing.assert_allclose(traj.Lambda[i], yj[n + n * n:].reshape(n, n), atol=1e-8)
        # Kalman jump written out independently (the paper's form).
        x, Sm, Lm = sol.y[:n, -1], sol.y[n:n + n * n, -1].reshape(n, n), sol.y[n + n * n:, -1]
        Lm = Lm.reshape(n, n)
        Lk = Sm @ s.C.T @ np.linalg.inv(s.C @ Sm @ s.C.T + s.R)
        Sp, Lp = Sm - Lk @ s.C @ Sm, Lm + Lk @ s.C @ Sm
        i = 5 * (k + 1)
        np.testing.assert_allclose(traj.Sigma[i], Sp, atol=1e-8)
        np.testing.assert_allclose(traj.Lambda[i], Lp, atol=1e-8)
        y = np.concatenate([x, Sp.ravel(), Lp.ravel()])


def test_trajectory_layout():
    s = sg.single_integrator()
    traj = sg.BeliefDynamics(s).propagate(sg.GaussianBelief([5, 5], 0.1 * np.eye(2)), [1, 0],
                                          steps=4, substeps=10)
    assert len(traj) == 41 and traj.total_cov.shape == (41, 2, 2)
    np.testing.assert_allclose(traj.times[::10], [0, 0.5, 1.0, 1.5, 2.0])
    np.testing.assert_allclose(traj.means[-1], [7, 5])


@pytest.mark.parametrize("make", [sg.double_integrator, triple_integrator])
def test_posterior_converges_to_the_discrete_riccati_steady_state(make):
    s = make()
    dyn = sg.BeliefDynamics(s)
    n = s.n_states
    traj = dyn.propagate(sg.GaussianBelief(np.zeros(n), np.eye(n)), np.zeros(s.n_controls),
                         steps=200, substeps=1)
    F, _, Qd = s.discretize()
    prior = solve_discrete_are(F.T, s.C.T, Qd, s.R)
    post = prior - prior @ s.C.T @ np.linalg.solve(s.C @ prior @ s.C.T + s.R, s.C @ prior)
    np.testing.assert_allclose(traj.Sigma[-1], post, rtol=1e-8, atol=1e-10)
    # The DT model's posterior obeys the same recursion.
    dt = sg.DiscreteBeliefDynamics(s).propagate(sg.GaussianBelief(np.zeros(n), np.eye(n)),
                                                np.zeros(s.n_controls), steps=200)
    np.testing.assert_allclose(dt.Sigma[-1], post, rtol=1e-8, atol=1e-10)


def test_dt_model_follows_discreteKF_equations():
    s = sg.double_integrator()
    dtm = sg.DiscreteBeliefDynamics(s)
    b0 = sg.GaussianBelief([5, 5, 0, 0], 0.1 * np.eye(4), 0.02 * np.eye(4))
    u = np.array([1.0, -1.0])
    Sm, b1 = dtm.step(b0, u)
    F, H, Qd, K = dtm.F, dtm.H, dtm.Qd, dtm.K
    Sm_ref = F @ b0.Sigma @ F.T + Qd
    Lk = Sm_ref @ s.C.T @ np.linalg.inv(s.C @ Sm_ref @ s.C.T + s.R)
    np.testing.assert_allclose(Sm, Sm_ref, atol=1e-14)
    np.testing.assert_allclose(b1.Sigma, Sm_ref - Lk @ s.C @ Sm_ref, atol=1e-12)
    np.testing.assert_allclose(
        b1.Lambda, (F - H @ K) @ b0.Lambda @ (F - H @ K).T + Lk @ s.C @ Sm_ref, atol=1e-12)
    np.testing.assert_allclose(b1.mean, F @ b0.mean + H @ u, atol=1e-14)
    traj = dtm.propagate(b0, u, steps=3)
    assert len(traj) == 4
    with pytest.raises(ValueError, match="measurement times only"):
        traj.sample(0.25)


def _closed_loop_mc(dyn, b0, U, n_rollouts, fine, rng):
    """Exact simulation of (x, x̂, x̄) under u = ǔ − K (x̂ − x̄) with an online Kalman filter."""
    s = dyn.system
    n = s.n_states
    K = dyn.K
    h = s.dt / fine
    # z = (x, x̂, x̄):  x' = Ax + B(ǔ − K x̂ + K x̄) + G w,  x̂' = Ax̂ + B(...),  x̄' = Ax̄ + Bǔ.
    Az = np.zeros((3 * n, 3 * n))
    Az[:n, :n] = s.A
    Az[:n, n:2 * n] = -s.B @ K
    Az[:n, 2 * n:] = s.B @ K
    Az[n:2 * n, n:2 * n] = s.A - s.B @ K
    Az[n:2 * n, 2 * n:] = s.B @ K
    Az[2 * n:, 2 * n:] = s.A
    Bz = np.vstack([s.B, s.B, s.B])
    Mz = np.zeros((3 * n, 3 * n))
    Mz[:n, :n] = s.process_noise
    from symgbt._linalg import exact_flow

    Fz, Hz, Qz = exact_flow(Az, Bz, Mz, h)
    Lq = np.linalg.cholesky(Qz[:n, :n] + 1e-300 * np.eye(n))
    x = b0.mean + rng.multivariate_normal(np.zeros(n), b0.Sigma, size=n_rollouts)
    xh = np.tile(b0.mean, (n_rollouts, 1))
    xb = np.tile(b0.mean, (n_rollouts, 1))
    Sig = b0.Sigma.copy()
    out = [x.copy()]
    for k in range(U.shape[0]):
        for _ in range(fine):
            z = np.hstack([x, xh, xb]) @ Fz.T + Hz @ U[k]
            x = z[:, :n] + rng.normal(size=(n_rollouts, n)) @ Lq.T
            xh, xb = z[:, n:2 * n], z[:, 2 * n:]
            out.append(x.copy())
        # Filter covariance prediction and the measurement update of the estimate.
        F, _, Qd = s.discretize()
        Sig = F @ Sig @ F.T + Qd
        S = s.C @ Sig @ s.C.T + s.R
        Lk = Sig @ s.C.T @ np.linalg.inv(S)
        zmeas = x @ s.C.T + rng.multivariate_normal(np.zeros(s.n_outputs), s.R, size=n_rollouts)
        xh = xh + (zmeas - xh @ s.C.T) @ Lk.T
        Sig = Sig - Lk @ s.C @ Sig
    return np.array(out)


def test_mean_and_total_covariance_agree_with_monte_carlo():
    s = triple_integrator()
    dyn = sg.BeliefDynamics(s)
    b0 = sg.GaussianBelief([1.0, 0.0, 0.0], np.diag([0.3, 0.1, 0.05]))
    U = np.array([[1.0], [-0.5], [0.3], [0.0]])
    N, fine = 20_000, 4
    X = _closed_loop_mc(dyn, b0, U, N, fine, np.random.default_rng(7))
    traj = dyn.propagate(b0, U, substeps=fine)
    n = s.n_states
    worst_mean, worst_cov = 0.0, 0.0
    for i in range(1, len(traj)):
        G = traj.total_cov[i]
        sd = np.sqrt(np.diag(G))
        z = (X[i].mean(axis=0) - traj.means[i]) / (sd / np.sqrt(N))
        worst_mean = max(worst_mean, np.max(np.abs(z)))
        C = np.cov(X[i].T)
        # Standard error of a Gaussian sample covariance entry: sqrt((G_ii G_jj + G_ij^2)/N).
        se = np.sqrt((np.outer(np.diag(G), np.diag(G)) + G**2) / N)
        worst_cov = max(worst_cov, np.max(np.abs(C - G) / se))
    # 16 instants x (3 means, 6 covariances): a 4.5-sigma band is exceeded with p < 1e-3.
    assert worst_mean < 4.5, worst_mean
    assert worst_cov < 4.5, worst_cov
    assert n == 3


@st.composite
def random_system(draw):
    seed = draw(st.integers(0, 2**31))
    r = np.random.default_rng(seed)
    n = int(r.integers(2, 5))
    m = int(r.integers(1, 3))
    p = int(r.integers(1, n + 1))
    for _ in range(50):
        A = r.normal(scale=0.7, size=(n, n))
        B, C = r.normal(size=(n, m)), r.normal(size=(p, n))
        Gm = r.normal(size=(n, n))
        try:
            return sg.LinearSystem(A, B, Gm, 0.1 * np.eye(n), C, 0.2 * np.eye(p),
                                   float(r.uniform(0.1, 1.0)), position=(0,)), r
        except ValueError:
            continue
    raise AssertionError("no controllable, observable draw")


@settings(max_examples=25, deadline=None)
@given(random_system())
def test_covariances_stay_symmetric_psd_and_gamma_is_continuous(sys_rng):
    s, r = sys_rng
    dyn = sg.BeliefDynamics(s)
    n = s.n_states
    L0 = r.normal(size=(n, n))
    b = sg.GaussianBelief(r.normal(size=n), L0 @ L0.T)
    for _ in range(4):
        X, S, L, post = dyn.interval(b, r.uniform(-1, 1, s.n_controls), substeps=3)
        for M in (*S, *L, post.Sigma, post.Lambda):
            np.testing.assert_allclose(M, M.T, atol=1e-12 * max(1, np.abs(M).max()))
            assert np.linalg.eigvalsh(M)[0] >= -1e-9 * max(1, np.abs(M).max())
        # Γ continuous across the jump.
        np.testing.assert_allclose(post.total_cov, S[-1] + L[-1],
                                   atol=1e-9 * max(1, np.abs(S[-1]).max()))
        b = post


def test_symbolic_rhs_and_jump_match_numpy():
    s = sg.double_integrator()
    dyn = sg.BeliefDynamics(s)
    r = np.random.default_rng(3)
    A_ = r.normal(size=(4, 4))
    b = sg.GaussianBelief(r.normal(size=4), A_ @ A_.T, 0.1 * np.eye(4))
    u = np.array([0.3, -0.2])
    got = [np.array(v) for v in dyn.rhs_function(b.mean, b.Sigma, b.Lambda, u)]
    want = dyn.derivative(b, u)
    for g, w in zip(got, want):
        np.testing.assert_allclose(g.reshape(w.shape), w, atol=1e-12)
    Sp, Lp = (np.array(v) for v in dyn.jump_function(b.Sigma, b.Lambda))
    Sp_ref, Lp_ref = dyn.update(b.Sigma, b.Lambda)
    np.testing.assert_allclose(Sp, Sp_ref, atol=1e-12)
    np.testing.assert_allclose(Lp, Lp_ref, atol=1e-12)
    np.testing.assert_allclose(
        expm(dyn.A_cl * 0.5), dyn.flow_tables(10).Phi_cl[-1], atol=1e-12)


def test_bad_propagation_input():
    s = sg.single_integrator()
    dyn = sg.BeliefDynamics(s)
    b0 = sg.GaussianBelief([5, 5], 0.1 * np.eye(2))
    with pytest.raises(TypeError, match=r"steps must be given when u is a single control"):
        dyn.propagate(b0, [1, 0])
    with pytest.raises(DimensionError, match=r"u must have shape \(2,\); got shape \(3,\)"):
        dyn.propagate(b0, [1, 0, 0], steps=2)
    with pytest.raises(DimensionError, match="steps must equal the number of controls"):
        dyn.propagate(b0, np.zeros((3, 2)), steps=2)
    with pytest.raises(DimensionError, match="b0 must have dimension 2; got 4"):
        dyn.propagate(sg.GaussianBelief(np.zeros(4), np.eye(4)), [1, 0], steps=1)
    with pytest.raises(DimensionError, match=r"K must have shape \(2, 2\); got shape \(2, 4\)"):
        sg.BeliefDynamics(s, K=np.zeros((2, 4)))


def test_dynamics_pickle_drops_symbolic_objects():
    import pickle

    dyn = sg.BeliefDynamics(sg.double_integrator())
    _ = dyn.rhs_function
    back = pickle.loads(pickle.dumps(dyn))
    assert back._symbolic is None
    np.testing.assert_allclose(back.K, dyn.K)


def test_flow_tables_are_shared_by_content_and_read_only():
    s = sg.double_integrator()
    a = sg.BeliefDynamics(s).flow_tables(10)
    b = sg.BeliefDynamics(sg.double_integrator()).flow_tables(10)
    assert a is b                                   # the same content: computed once
    assert sg.BeliefDynamics(s).flow_tables(5) is not a
    with pytest.raises(ValueError):
        a.Phi[0, 0, 0] = 2.0                        # shared, so nobody may change it
