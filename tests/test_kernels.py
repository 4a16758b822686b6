import os
import pickle

import casadi as ca
import numpy as np
import pytest
from _helpers import triple_integrator

import symgbt as sg
from symgbt import kernels
from symgbt.barriers import risk_quantile, state_barrier
from symgbt.constraints import Constraints
from symgbt.geometry import closest_point_halfspace, lift_halfspace
from symgbt.kernels import IntervalKernel, interval_reference


def hexagon(center, radius):
    ang = np.linspace(0, 2 * np.pi, 7)[:-1]
    H = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    return sg.Polytope(H, H @ np.asarray(center) + radius)


def env4_constraints(system, polytopes=()):
    obs = sg.benchmarks.problem("env4").obstacles + list(polytopes)
    vel = sg.Box([-10, -10], [10, 10]) if system.n_states == 4 else None
    return Constraints.build(system, obs, control_bounds=sg.Box([-10, -10], [10, 10]),
                                     workspace=sg.Box([0, 0], [50, 50]), velocity_bounds=vel)


def random_beliefs(n, m, count, rng, scale=1.0):
    for _ in range(count):
        A, Bm = rng.normal(size=(n, n)), rng.normal(size=(n, n))
        mean = np.concatenate([rng.uniform(0, 50, 2), rng.normal(scale=2, size=n - 2)])
        yield (mean, 0.05 * np.eye(n) + 0.05 * scale * A @ A.T, 0.02 * scale * Bm @ Bm.T,
               rng.uniform(-3, 3, m))


def assert_matches(out, ref, tol=1e-10):
    for name in ("h", "condition", "mean", "Sigma", "Lambda"):
        a, b = getattr(out, name), getattr(ref, name)
        scale = max(1.0, np.max(np.abs(b)))
        np.testing.assert_allclose(a, b, atol=tol * scale, err_msg=name)
    if ref.capacity is not None:
        finite = np.abs(ref.capacity) < 1e29
        np.testing.assert_array_equal(np.abs(out.capacity) < 1e29, finite)
        np.testing.assert_allclose(out.capacity[finite], ref.capacity[finite], rtol=1e-9,
                                   atol=1e-9)
        np.testing.assert_allclose(out.risk, ref.risk, atol=1e-12)


@pytest.mark.parametrize("risk, check", [("uniform", "barrier"), ("tight", "barrier"),
                                         ("tight", "dense")])
def test_kernel_matches_numpy_reference_double_integrator(risk, check, rng):
    s = sg.double_integrator()
    dyn = sg.BeliefDynamics(s)
    cons = env4_constraints(s, [hexagon((30, 45), 3.0)])
    M = cons.n_constraints
    assert M == 7 + 1 + 4 + 4 + 4
    c = risk_quantile(np.full(M, 0.1 / M))
    k = IntervalKernel(dyn, cons, c, risk=risk, check=check)
    assert k.backend == "jit"
    for x, S, L, u in random_beliefs(4, 2, 40, rng):
        out = k(x, S, L, u)
        ref = interval_reference(dyn, cons, c, x, S, L, u, risk=risk, check=check)
        assert_matches(out, ref)
        # the kernel's own verdict: how many h and ḣ + λh fail
        assert k.violations[0] == np.count_nonzero(~(out.h >= 0)) + np.count_nonzero(
            ~(out.condition >= 0))



def test_kernel_chain_matches_the_numpy_propagation(rng):
    # the plan's interval ends by the compiled flow and jump: the numpy recursion's numbers,
    # with a measurement missing and another R among them
    s = sg.double_integrator()
    dyn = sg.BeliefDynamics(s)
    cons = env4_constraints(s)
    c = risk_quantile(np.full(cons.n_constraints, 0.1 / cons.n_constraints))
    k = IntervalKernel(dyn, cons, c)
    x, S, L, _ = next(random_beliefs(4, 2, 1, rng))
    U = rng.uniform(-2, 2, (9, 2))
    noises = [s.R, s.R, None, 4.0 * s.R, s.R, None, None, s.R, 0.5 * s.R]
    X, Ss, Ls = k.chain(x, S, L, U, noises)
    b = sg.GaussianBelief(x, S, L)
    ref = dyn.propagate(b, U, substeps=10, schedule=sg.sensing.Schedule(noises))
    assert X.shape == (10, 4) and Ss.shape == (10, 4, 4)
    for A, B in ((X, ref.means[::10]), (Ss, ref.Sigma[::10]), (Ls, ref.Lambda[::10])):
        np.testing.assert_allclose(A, B, rtol=1e-11, atol=1e-12)
    chained = dyn.propagate(b, U, substeps=10, schedule=sg.sensing.Schedule(noises),
                            chain=k.chain)
    for name in ("means", "Sigma", "Lambda"):
        np.testing.assert_allclose(getattr(chained, name), getattr(ref, name), rtol=1e-11,
                                   atol=1e-12)


@pytest.mark.parametrize("make", [sg.single_integrator, triple_integrator])
def test_kernel_matches_reference_other_systems(make, rng):
    s = make()
    dyn = sg.BeliefDynamics(s)
    if s.n_states == 3:  # 1-D workspace, one control
        cons = Constraints.build(
            s, [sg.Box([10.0], [12.0]), sg.Polytope([[1.0], [-1.0]], [30.0, -25.0])],
            halfspaces=[([0.0, 1.0, 0.0], -5.0)], control_bounds=sg.Box([-3.0], [3.0]),
            workspace=sg.Box([0.0], [50.0]), velocity_bounds=sg.Box([-4, -4], [4, 4]))
    else:
        cons = env4_constraints(s)
    c = risk_quantile(np.full(cons.n_constraints, 0.01))
    for substeps in (4, 10):
        k = IntervalKernel(dyn, cons, c, substeps=substeps, barrier_rate=3.0, risk="tight")
        for x0, S0, L0, u in random_beliefs(s.n_states, s.n_controls, 15, rng) if s.n_states > 2 \
                else ((rng.uniform(0, 50, 2), 0.1 * np.eye(2), 0.01 * np.eye(2),
                       rng.uniform(-5, 5, 2)) for _ in range(15)):
            x0 = x0.copy()
            x0[0] = rng.uniform(0, 50)
            ref = interval_reference(dyn, cons, c, x0, S0, L0, u, substeps=substeps,
                                     barrier_rate=3.0, risk="tight")
            assert_matches(k(x0, S0, L0, u), ref)


def test_kernel_agrees_with_the_barrier_functions(rng):
    """The box barrier at a grid point equals h of the Euclidean half-space (independent path)."""
    s = sg.double_integrator()
    dyn = sg.BeliefDynamics(s)
    box = sg.Box([17, 17], [33, 33])
    cons = Constraints.build(s, [box])
    k = IntervalKernel(dyn, cons, [risk_quantile(0.01)], substeps=5)
    b0 = sg.GaussianBelief([10, 12, 1, 0.5], 0.1 * np.eye(4), 0.03 * np.eye(4))
    u = np.array([0.5, 1.0])
    out = k(b0.mean, b0.Sigma, b0.Lambda, u).copy()
    X, S, L, post = dyn.interval(b0, u, 5)
    for j in range(6):
        hs = closest_point_halfspace(box, X[j, :2])
        a, g = lift_halfspace(hs, (0, 1), 4)
        assert out.h[j, 0] == pytest.approx(state_barrier(X[j], S[j] + L[j], a, g, 0.01),
                                            abs=1e-10)
    np.testing.assert_allclose(out.Sigma, post.Sigma, atol=1e-12)
    np.testing.assert_allclose(out.Lambda, post.Lambda, atol=1e-12)


def test_inside_an_obstacle_is_never_safe():
    s = sg.single_integrator()
    cons = Constraints.build(s, [sg.Box([17, 17], [33, 33])])
    k = IntervalKernel(sg.BeliefDynamics(s), cons, [2.0])
    out = k([20.0, 25.0], 0.1 * np.eye(2), np.zeros((2, 2)), [0.0, 0.0])
    assert np.all(out.h < 0)


def test_sx_backend_and_no_compiler_fallback(rng, monkeypatch):
    s = sg.double_integrator()
    dyn = sg.BeliefDynamics(s)
    cons = env4_constraints(s)
    c = risk_quantile(np.full(cons.n_constraints, 0.005))
    jit = IntervalKernel(dyn, cons, c)
    sx = IntervalKernel(dyn, cons, c, backend="sx")
    assert sx.backend == "sx"
    monkeypatch.setattr(kernels._compile, "_WARNED_NO_CC", False)
    monkeypatch.setenv("CC", "/nonexistent/cc")
    monkeypatch.setenv("SYMGBT_CACHE_DIR", os.environ["SYMGBT_CACHE_DIR"] + "-nocc")
    with pytest.warns(RuntimeWarning, match="no C compiler found"):
        vm = IntervalKernel(dyn, cons, c, substeps=7)
    assert vm.backend == "sx"
    with pytest.raises(sg.errors.ArgumentError, match="needs a C compiler"):
        IntervalKernel(dyn, cons, c, substeps=7, backend="jit")
    for x, S, L, u in random_beliefs(4, 2, 5, rng):
        a = jit(x, S, L, u).copy()
        b = sx(x, S, L, u)
        assert_matches(b, a, tol=1e-12)
        assert_matches(vm(x, S, L, u), interval_reference(dyn, cons, c, x, S, L, u, substeps=7))


def test_compiled_kernel_is_cached_on_disk(tmp_path, monkeypatch):
    monkeypatch.setenv("SYMGBT_CACHE_DIR", str(tmp_path / "cache"))
    s = sg.single_integrator()
    cons = Constraints.build(s, [sg.Box([17, 17], [33, 33])])
    dyn = sg.BeliefDynamics(s)
    k1 = IntervalKernel(dyn, cons, [2.0])
    assert k1.library.parent == tmp_path / "cache"
    mtime = k1.library.stat().st_mtime_ns
    # Different Δt, gain and obstacle position: same structure, no recompile.
    s2 = sg.single_integrator(dt=0.25)
    dyn2 = sg.BeliefDynamics(s2, K=2 * dyn.K)
    cons2 = Constraints.build(s2, [sg.Box([5, 5], [9, 30])])
    k2 = IntervalKernel(dyn2, cons2, [2.5])
    assert k2.library == k1.library and k2.library.stat().st_mtime_ns == mtime
    x = ([3.0, 4.0], 0.1 * np.eye(2), 0.02 * np.eye(2), [1.0, 2.0])
    assert_matches(k2(*x), interval_reference(dyn2, cons2, [2.5], *x))
    assert not any(p.suffix in (".so", ".c") for p in __import__("pathlib").Path.cwd().iterdir())
    with pytest.raises(TypeError, match="cannot be pickled"):
        pickle.dumps(k1)


def test_set_quantiles_without_rebuild():
    s = sg.single_integrator()
    cons = Constraints.build(s, [sg.Box([17, 17], [33, 33])])
    dyn = sg.BeliefDynamics(s)
    k = IntervalKernel(dyn, cons, [1.0])
    x = ([10.0, 10.0], 0.1 * np.eye(2), 0.02 * np.eye(2), [1.0, 1.0])
    k.set_quantiles([3.0])
    assert_matches(k(*x), interval_reference(dyn, cons, [3.0], *x))


def test_bad_kernel_input():
    s = sg.single_integrator()
    dyn = sg.BeliefDynamics(s)
    cons = Constraints.build(s, [sg.Box([17, 17], [33, 33])])
    with pytest.raises(ValueError, match="risk must be one of"):
        IntervalKernel(dyn, cons, [1.0], risk="loose")
    with pytest.raises(ValueError, match="check must be one of"):
        IntervalKernel(dyn, cons, [1.0], check="sometimes")
    with pytest.raises(sg.errors.DimensionError, match=r"quantiles must have shape \(1,\)"):
        IntervalKernel(dyn, cons, [1.0, 2.0])
    with pytest.raises(sg.errors.DimensionError, match="obstacles must be 2-D"):
        Constraints.build(s, [sg.Box([0, 0, 0], [1, 1, 1])])
    with pytest.raises(ValueError, match="barrier_rate must be a positive finite number"):
        IntervalKernel(dyn, cons, [1.0], barrier_rate=0.0)


def hexagon_kernel():
    """The single integrator's kernel around a hexagon with a control box (4 sub-steps)."""
    s = sg.single_integrator()
    cons = Constraints.build(s, [hexagon((30, 30), 4.0)],
                             control_bounds=sg.Box([-4, -4], [4, 4]))
    c = risk_quantile(np.full(cons.n_constraints, 0.02))
    return s, IntervalKernel(sg.BeliefDynamics(s), cons, c, substeps=4)


def test_lanes_step_runs_bit_for_bit_as_the_kernel(rng):
    # 8 runs (two groups of lanes) of up to 3 intervals, each interval with its own control,
    # measurement covariance or none; every lane's numbers are the kernel's to the bit
    s, k = hexagon_kernel()
    lanes = k.lanes(2, 3)
    assert lanes is not None and lanes.u.shape == (3, 2, kernels.LANES, 2)
    runs, start = 2 * kernels.LANES, []
    for r, (x, S, L, _) in enumerate(random_beliefs(2, 2, runs, rng)):
        g, lane = divmod(r, kernels.LANES)
        lanes.mean[g, lane], lanes.Sigma[g, lane], lanes.Lambda[g, lane] = x, S, L
        start.append((x, S, L))
    U = rng.uniform(-5, 5, (3, runs, 2))            # some beyond the control bounds
    noises = [[None if rng.random() < 0.3 else rng.uniform(0.5, 2) * s.R for _ in range(runs)]
              for _ in range(3)]
    for j in range(3):
        for r in range(runs):
            g, lane = divmod(r, kernels.LANES)
            lanes.u[j, g, lane] = U[j, r]
            R = noises[j][r]
            lanes.R[j, g, lane] = (s.R if R is None else R).T
            lanes.measured[j, g, lane] = R is not None
    lanes.evaluate([2, 2, 1])                     # the last interval for the first group only
    failed = 0
    for r in range(runs):
        g, lane = divmod(r, kernels.LANES)
        x, S, L = start[r]
        for j in range(3 if g == 0 else 2):
            k.set_measurement(noises[j][r])
            out = k(x, S, L, U[j, r])
            for a, b in ((lanes.end_mean, out.mean), (lanes.end_Sigma, out.Sigma),
                         (lanes.end_Lambda, out.Lambda), (lanes.violations, k.violations[0])):
                np.testing.assert_array_equal(a[j, g, lane], b)
            failed += k.violations[0] > 0
            x, S, L = out.mean.copy(), out.Sigma.copy(), out.Lambda.copy()
    assert 0 < failed < 20                        # the check both passes and fails here
    with pytest.raises(ValueError, match="at most 3 steps of at most 2 groups"):
        lanes.evaluate([3])


def test_kernel_run_is_its_calls_one_by_one_bit_for_bit(rng):
    # runs of up to 12 intervals, each with a measurement of a table row (one measuring
    # nothing), some beyond the control bounds: the compiled loop records what the calls
    # one by one give, to the bit, and stops where the first violation is counted, with
    # that interval's barrier values in the kernel's outputs; the Python loop is the same
    s, k = hexagon_kernel()
    table = (np.array([s.R.T, 0.5 * s.R.T, 3.0 * s.R.T]).reshape(3, -1), np.array([0., 1, 1]))
    stops = set()
    for i, (x, S, L, _) in enumerate(random_beliefs(2, 2, 30, rng)):
        U = rng.uniform(-1, 1, (12, 2)) * (4.5 if i % 2 else 0.5)
        rows = rng.integers(0, 3, 12)
        results = []
        for run in (k.run, k._python_run):
            k.inputs[0][:], k.inputs[1][:], k.inputs[2][:] = x, S.ravel(), L.ravel()
            X, Ss, Ls, done = run(U, rows, table)
            results.append((X[:done].copy(), Ss[:done].copy(), Ls[:done].copy(), done,
                            k.barrier_values.copy()))
        (X, Ss, Ls, done, values), other = results
        for a, b in zip(results[0][:4], other[:4]):
            np.testing.assert_array_equal(a, b)
        if done < 12:
            np.testing.assert_array_equal(values, other[4])
        stops.add(done == 12)
        xi, Si, Li = x, S, L
        for j in range(done + 1 if done < 12 else 12):
            R = table[0][rows[j]].reshape(2, 2).T
            k.set_measurement(R if table[1][rows[j]] else None)
            out = k(xi, Si, Li, U[j])
            if j == done:                  # the interval that stopped the run
                assert k.violations[0] > 0
                np.testing.assert_array_equal(k.barrier_values, values)
                break
            assert k.violations[0] == 0
            for a, b in ((X[j], out.mean), (Ss[j], out.Sigma), (Ls[j], out.Lambda)):
                np.testing.assert_array_equal(a, b)
            xi, Si, Li = out.mean.copy(), out.Sigma.copy(), out.Lambda.copy()
    assert stops == {True, False}           # runs both end and stop here
    # without a stop every interval is recorded, violations or not
    k.inputs[0][:], k.inputs[1][:], k.inputs[2][:] = x, S.ravel(), L.ravel()
    assert k.run(rng.uniform(-9, 9, (5, 2)), stop=False)[3] == 5
    assert k.run(np.zeros((0, 2)))[3] == k._python_run(np.zeros((0, 2)))[3] == 0
    X, Ss, Ls = k.chain(x, S, L, np.zeros((0, 2)), [])      # no interval: the start alone
    np.testing.assert_array_equal(X, x[None])


def test_lane_source_needs_sx_operations_it_knows():
    from symgbt.kernels.lanes import lane_source
    x = ca.MX.sym("x")
    with pytest.raises(TypeError, match="needs an SX function"):
        lane_source(ca.Function("f", [x], [2 * x]), "f", [True])
    y = ca.SX.sym("y")
    with pytest.raises(NotImplementedError, match="has no lane form"):
        lane_source(ca.Function("g", [y], [ca.sign(y)]), "g", [True])
    text = lane_source(ca.Function("h", [y], [ca.erf(y) + ca.sqrt(y)]), "h", [False])
    assert "void h(int64_t groups" in text and "void h_steps(" in text


def test_the_compiled_grid_verdict_is_numpy_s(rng, monkeypatch):
    # the constraint named for a failed interval: the first grid point's first violated
    # constraint in C order, -1 when all hold, with NaNs as numpy's min and argmax have them,
    # and without the barrier condition whether or not there are conditions
    import symgbt.models._check as check
    from symgbt.kernels.small import compiled_grid_verdict
    assert compiled_grid_verdict() is not None
    cases = []
    for t in range(600):
        N, M = int(rng.integers(1, 15)), int(rng.integers(1, 12))
        h, cond = rng.uniform(0.0, 1.0, (N, M)), rng.uniform(0.0, 1.0, (N, M))
        for a in (h, cond):
            for _ in range(int(rng.integers(0, 3))):
                a[rng.integers(N), rng.integers(M)] = rng.choice([-1e-9, -2.0, np.nan, 0.0])
        if not t % 3 and t % 2:  # without the barrier condition there may be none
            cond = None
        cases.append((h, cond, bool(t % 3), check.grid_verdict(h, cond, None, None,
                                                               bool(t % 3), 0.05)))
    monkeypatch.setattr(check, "compiled_grid_verdict", lambda: None)
    verdicts = [check.grid_verdict(h, c, None, None, b, 0.05) for h, c, b, _ in cases]
    assert verdicts == [v for *_, v in cases]
    assert 100 < sum(v == -1 for v in verdicts) < 500 and len(set(verdicts)) > 8
