"""The planning problem: system, gain, start belief, environment, control bounds and risk.

A :class:`Problem` is checked when it is made, with errors that say what to change:

* a start belief that already violates a chance constraint names the constraint, its
  barrier value ``h = αᵀx̄ − γ − c(δ)σ`` and the two parts of it;
* a goal outside the workspace, inside an obstacle, or too small for the belief's own
  steady-state spread to meet the goal test ``P(x ∈ X_goal) ≥ 1 − P_safe``;
* control bounds that the feedback makes unreachable: with the steady-state estimate
  covariance ``Λ∞`` the control ``u = ǔ − K(x̂ − x̌)`` spreads by
  ``σ_j = sqrt(βⱼᵀKΛ∞Kᵀβⱼ)`` along each face, and no nominal ``ǔ`` keeps every face with its
  risk when the tightened set ``{ǔ : βⱼᵀǔ ≥ ηⱼ + c(δⱼ)σⱼ}`` is empty.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linprog

from ._validation import as_positive, as_probability
from .barriers import quantile_risk, risk_quantile, uniform_risk
from .belief import GaussianBelief
from .dynamics import BeliefDynamics, DiscreteBeliefDynamics, FlowTables
from .errors import (
    DimensionError,
    InfeasibleControlError,
    InfeasibleStartError,
    InvalidGoalError,
    PolytopeError,
)
from .geometry import Box, Polytope
from .kernels import IntervalConstraints, interval_reference
from .systems import LinearSystem, check_gain, dlqr_gain, lqr_gain

__all__ = ["Problem", "load_toml"]

_RISKS = ("uniform", "tight")
_CHECKS = ("barrier", "dense")
_AXES = "xyzw"


class Problem:
    """A chance-constrained motion-planning problem in Gaussian belief space.

    Parameters
    ----------
    system : LinearSystem
        The linear SDE and its sensor.
    start : GaussianBelief
        Belief at ``t0 = 0`` (``Lambda`` zero unless given).
    obstacles : sequence of Polytope
        Convex obstacles in workspace coordinates.
    goal : Polytope
        Goal region in workspace coordinates.
    bounds : Box
        Workspace keep-in bounds.
    control_bounds : Polytope
        The control set ``U`` (nominal controls and their feedback spread must stay in it).
    p_safe : float
        Bound on the total risk at every instant, in (0, 1).
    gain : array_like, shape (m, n), optional
        Feedback gain of the continuous-time controller; continuous LQR with identity
        weights by default. The discrete-time baseline always uses the discrete LQR gain
        (:attr:`dt_gain`).
    velocity_bounds : Box, optional
        Keep-in bounds of the velocity components (the non-position states, in order).
    substeps : int
        Grid sub-steps ``m`` per measurement interval for the continuous-time check.
    risk : {"uniform", "tight"}
        Risk allocation: ``P_safe / M`` per constraint (the paper) or exactly the risk each
        constraint needs, summed and compared with ``P_safe``.
    barrier_rate : float, optional
        ``λ`` of the barrier condition ``ḣ + λh ≥ 0``; ``1/δt = m/Δt`` by default.
    check : {"barrier", "dense"}
        ``"barrier"`` checks ``h ≥ 0`` and ``ḣ + λh ≥ 0`` at every grid point (the paper);
        ``"dense"`` checks ``h ≥ 0`` only.

    Raises
    ------
    InfeasibleStartError
        If the start belief violates a state constraint.
    InvalidGoalError
        If the goal misses the workspace, lies inside an obstacle or is too small.
    InfeasibleControlError
        If no nominal control keeps the control chance constraints at steady state.
    """

    def __init__(self, system, start, obstacles, goal, bounds, control_bounds, p_safe,
                 gain=None, velocity_bounds=None, substeps=10, risk="uniform",
                 barrier_rate=None, check="barrier"):
        if not isinstance(system, LinearSystem):
            raise TypeError(f"system must be a LinearSystem; got {type(system).__name__}.")
        self.system = system
        n, d = system.n_states, len(system.position)
        if not isinstance(start, GaussianBelief):
            raise TypeError(f"start must be a GaussianBelief; got {type(start).__name__}.")
        if start.n != n:
            raise DimensionError(f"start must be a belief of dimension {n}; got {start.n}.")
        self.start = start
        self.obstacles = list(obstacles)
        for i, o in enumerate(self.obstacles):
            _check_polytope(f"obstacles[{i}]", o, d)
        _check_polytope("goal", goal, d)
        self.goal = goal
        if not isinstance(bounds, Box):
            raise TypeError(f"bounds must be a Box (the workspace); got {type(bounds).__name__}.")
        _check_polytope("bounds", bounds, d)
        self.bounds = bounds
        _check_polytope("control_bounds", control_bounds, system.n_controls)
        self.control_bounds = control_bounds
        if velocity_bounds is not None:
            if not isinstance(velocity_bounds, Box):
                raise TypeError(
                    f"velocity_bounds must be a Box; got {type(velocity_bounds).__name__}."
                )
            nv = len(system.velocity)
            if nv == 0:
                raise DimensionError(
                    "velocity_bounds must be None for a system whose states are all positions."
                )
            _check_polytope("velocity_bounds", velocity_bounds, nv)
        self.velocity_bounds = velocity_bounds
        self.p_safe = as_probability("p_safe", p_safe)
        self.gain = lqr_gain(system) if gain is None else check_gain(system, gain, "gain")
        self.substeps = as_positive("substeps", substeps, integer=True)
        if risk not in _RISKS:
            raise ValueError(f"risk must be one of {_RISKS}; got {risk!r}.")
        if check not in _CHECKS:
            raise ValueError(f"check must be one of {_CHECKS}; got {check!r}.")
        self.risk, self.check = risk, check
        self.barrier_rate = (self.substeps / system.dt if barrier_rate is None
                             else as_positive("barrier_rate", barrier_rate))
        self.constraints = IntervalConstraints.build(
            system, self.obstacles, control_bounds=control_bounds, workspace=bounds,
            velocity_bounds=velocity_bounds,
        )
        self.constraint_names = _constraint_names(self)
        M = self.constraints.n_constraints
        self.quantiles = np.full(M, risk_quantile(uniform_risk(self.p_safe, M)))
        self._dynamics = self._dt_dynamics = None
        self._validate()

    # ---------------------------------------------------------------- derived
    @property
    def n_constraints(self):
        """``M``: one per obstacle, every keep-in face and every control face."""
        return self.constraints.n_constraints

    @property
    def state_columns(self):
        """Boolean mask of the state constraints among the ``M`` (the rest are controls)."""
        return np.array([k != "control" for k in self.constraints.kinds])

    @property
    def dynamics(self):
        """The continuous-time belief model with :attr:`gain`."""
        if self._dynamics is None:
            self._dynamics = BeliefDynamics(self.system, self.gain)
        return self._dynamics

    @property
    def dt_gain(self):
        """The discrete LQR gain ``K_d`` of the discrete-time baseline."""
        return self.dt_dynamics.K

    @property
    def dt_dynamics(self):
        """The discrete-time belief model with :attr:`dt_gain`."""
        if self._dt_dynamics is None:
            self._dt_dynamics = DiscreteBeliefDynamics(self.system, dlqr_gain(self.system))
        return self._dt_dynamics

    @property
    def sample_indices(self):
        """State indices the planners sample: the positions, then bounded velocities."""
        idx = list(self.system.position)
        if self.velocity_bounds is not None:
            idx += list(self.system.velocity)
        return np.array(idx, dtype=int)

    @property
    def sample_bounds(self):
        """``(lo, hi)`` of the sampled components (:attr:`sample_indices`)."""
        lo, hi = [self.bounds.lo], [self.bounds.hi]
        if self.velocity_bounds is not None:
            lo.append(self.velocity_bounds.lo)
            hi.append(self.velocity_bounds.hi)
        return np.concatenate(lo), np.concatenate(hi)

    def replace(self, **changes):
        """A copy of the problem with some constructor arguments changed.

        Parameters
        ----------
        **changes
            Constructor arguments to change (``p_safe=0.05``, ``check="dense"``, ...).

        Returns
        -------
        Problem
        """
        args = self._arguments()
        unknown = set(changes) - set(args)
        if unknown:
            raise TypeError(f"replace() got unknown arguments {sorted(unknown)}; "
                            f"expected some of {sorted(args)}.")
        args.update(changes)
        if "substeps" in changes and "barrier_rate" not in changes and self._default_rate:
            args["barrier_rate"] = None
        return Problem(**args)

    @property
    def _default_rate(self):
        return self.barrier_rate == self.substeps / self.system.dt

    def _arguments(self):
        return dict(system=self.system, start=self.start, obstacles=self.obstacles,
                    goal=self.goal, bounds=self.bounds, control_bounds=self.control_bounds,
                    p_safe=self.p_safe, gain=self.gain, velocity_bounds=self.velocity_bounds,
                    substeps=self.substeps, risk=self.risk, barrier_rate=self.barrier_rate,
                    check=self.check)

    # ---------------------------------------------------------------- I/O
    def to_dict(self):
        """Plain-data form (lists, floats and strings) for saving."""
        return {
            "system": self.system.to_dict(),
            "start": self.start.to_dict(),
            "obstacles": [o.to_dict() for o in self.obstacles],
            "goal": self.goal.to_dict(),
            "bounds": self.bounds.to_dict(),
            "control_bounds": self.control_bounds.to_dict(),
            "velocity_bounds": (None if self.velocity_bounds is None
                                else self.velocity_bounds.to_dict()),
            "p_safe": self.p_safe,
            "gain": self.gain.tolist(),
            "substeps": self.substeps,
            "risk": self.risk,
            "barrier_rate": self.barrier_rate,
            "check": self.check,
        }

    @classmethod
    def from_dict(cls, data):
        """Inverse of :meth:`to_dict`.

        Parameters
        ----------
        data : dict
            As produced by :meth:`to_dict`.

        Returns
        -------
        Problem
        """
        vb = data.get("velocity_bounds")
        return cls(
            LinearSystem.from_dict(data["system"]),
            GaussianBelief.from_dict(data["start"]),
            [Polytope.from_dict(o) for o in data["obstacles"]],
            Polytope.from_dict(data["goal"]),
            Polytope.from_dict(data["bounds"]),
            Polytope.from_dict(data["control_bounds"]),
            data["p_safe"],
            gain=data.get("gain"),
            velocity_bounds=None if vb is None else Polytope.from_dict(vb),
            substeps=data.get("substeps", 10),
            risk=data.get("risk", "uniform"),
            barrier_rate=data.get("barrier_rate"),
            check=data.get("check", "barrier"),
        )

    def __repr__(self):
        return (f"Problem(n={self.system.n_states}, obstacles={len(self.obstacles)}, "
                f"M={self.n_constraints}, p_safe={self.p_safe}, risk={self.risk!r}, "
                f"check={self.check!r}, barrier_rate={self.barrier_rate:g})")

    # ---------------------------------------------------------------- checks
    def _validate(self):
        self._check_start()
        steady = steady_state(self.dynamics.flow_tables(self.substeps), self.dynamics)
        self._check_goal(steady)
        check_control_reachable(self, self.gain, steady, "the continuous LQR gain")

    def _check_start(self):
        b = self.start
        one = _single_point(self.system)
        state = self.state_columns
        u0 = np.zeros(self.system.n_controls)
        args = (self.dynamics, self.constraints)
        h = interval_reference(*args, self.quantiles, b.mean, b.Sigma, b.Lambda, u0,
                               tables=one, check="dense").h[0]
        margin = interval_reference(*args, np.zeros_like(self.quantiles), b.mean, b.Sigma,
                                    b.Lambda, u0, tables=one, check="dense").h[0]
        spread = np.where(self.quantiles > 0, (margin - h) / self.quantiles, 0.0)
        if self.risk == "uniform":
            bad = np.flatnonzero(state & (h < 0))
            if bad.size:
                j = bad[np.argmin(h[bad])]
                raise InfeasibleStartError(
                    f"start must satisfy every chance constraint; it violates "
                    f"{self.constraint_names[j]}: h = {h[j]:.4g} < 0 (margin {margin[j]:.4g} "
                    f"minus c(δ)σ = {self.quantiles[j]:.3g} × {spread[j]:.4g}, "
                    f"δ = {self.p_safe / self.n_constraints:.3g})."
                )
        else:
            with np.errstate(divide="ignore", invalid="ignore"):
                z = np.where(spread > 0, margin / np.where(spread > 0, spread, 1.0),
                             np.where(margin >= 0, np.inf, -np.inf))
            risks = np.where(state, quantile_risk(z), 0.0)
            if risks.sum() > self.p_safe:
                j = int(np.argmax(risks))
                raise InfeasibleStartError(
                    f"start must keep the total risk below p_safe = {self.p_safe:g}; it needs "
                    f"{risks.sum():.4g}, most of it from {self.constraint_names[j]} "
                    f"(risk {risks[j]:.4g}, margin {margin[j]:.4g}, σ = {spread[j]:.4g})."
                )

    def _check_goal(self, steady):
        ws, goal = self.bounds, self.goal
        try:
            inside = Polytope(np.vstack([goal.H, ws.H]), np.concatenate([goal.g, ws.g]))
        except PolytopeError:
            raise InvalidGoalError(
                f"goal must overlap the workspace {ws!r} with non-empty interior; got {goal!r}."
            ) from None
        verts = inside.vertices()
        for i, o in enumerate(self.obstacles):
            if np.all(o.contains(verts, tol=1e-9)):
                raise InvalidGoalError(
                    f"goal must not lie inside an obstacle; its part in the workspace is "
                    f"inside obstacles[{i}] = {o!r}."
                )
        pos = list(self.system.position)
        G = steady["Gamma_meas"][np.ix_(pos, pos)]
        risk = goal_risk(goal, inside.chebyshev_center, G)
        if risk > self.p_safe:
            raise InvalidGoalError(
                f"goal must be large enough for the goal test P(x in goal) >= 1 - p_safe; even "
                f"at its centre the steady-state spread leaves {risk:.3g} > p_safe = "
                f"{self.p_safe:g} outside it."
            )


# --------------------------------------------------------------------------- helpers
def _check_polytope(name, value, dim):
    if not isinstance(value, Polytope):
        raise TypeError(f"{name} must be a Polytope; got {type(value).__name__}.")
    if value.dim != dim:
        raise DimensionError(f"{name} must be {dim}-D; got a {value.dim}-D polytope.")


def _single_point(system):
    n, m = system.n_states, system.n_controls
    eye, zero = np.eye(n)[None], np.zeros((1, n, n))
    return FlowTables(np.zeros(1), eye, np.zeros((1, n, m)), zero, eye.copy())


def _constraint_names(problem):
    """Readable names of the ``M`` constraints, in kernel order."""
    names = []
    obs = list(enumerate(problem.obstacles))
    ordered = [io for io in obs if isinstance(io[1], Box)] + \
              [io for io in obs if not isinstance(io[1], Box)]
    names += [f"obstacles[{i}] {o!r}" for i, o in ordered]
    for box, kind, label in ((problem.bounds, "workspace", "p"),
                             (problem.velocity_bounds, "velocity", "v")):
        if box is None:
            continue
        for i in range(box.dim):
            ax = _AXES[i] if box.dim <= 4 else str(i)
            names += [f"{kind} bound {label}_{ax} >= {box.lo[i]:g}",
                      f"{kind} bound {label}_{ax} <= {box.hi[i]:g}"]
    U = problem.control_bounds
    if isinstance(U, Box):
        d = U.dim
        ax = [_AXES[i] if d <= 4 else str(i) for i in range(d)]
        names += [f"control bound u_{a} <= {h:g}" for a, h in zip(ax, U.hi)]
        names += [f"control bound u_{a} >= {lo:g}" for a, lo in zip(ax, U.lo)]
    else:
        Hn, gn = U.unit_faces
        names += [f"control face {j} ({np.array2string(Hn[j], precision=3)}·u <= {gn[j]:.4g})"
                  for j in range(len(gn))]
    return names


def steady_state(tables, dynamics, max_intervals=1000, tol=1e-12, start=None):
    """The periodic steady state of the covariances under repeated intervals.

    Parameters
    ----------
    tables : FlowTables
        Grid of one interval (CT dense grid, or the DT model's two-point grid).
    dynamics : BeliefDynamics
        Provides the Kalman jump.
    max_intervals : int
        Iteration cap.
    tol : float
        Convergence tolerance on the posterior covariances.
    start : GaussianBelief, optional
        Where to start the iteration (zero covariances by default); the transient from it is
        returned too.

    Returns
    -------
    dict
        ``Sigma``, ``Lambda`` (grid over one steady interval, (N, n, n)), ``Gamma_meas``
        (total covariance at a measurement time) and ``Lambda_transient`` (every grid point
        of every interval until convergence, (k N, n, n)).
    """
    n = tables.Phi.shape[1]
    S, L = np.zeros((n, n)), np.zeros((n, n))
    if start is not None:
        S, L = start.Sigma.copy(), start.Lambda.copy()
    PhiT, PclT = np.swapaxes(tables.Phi, 1, 2), np.swapaxes(tables.Phi_cl, 1, 2)
    transient = []
    for _ in range(max_intervals):
        Sg = tables.Phi @ S @ PhiT + tables.W
        Lg = tables.Phi_cl @ L @ PclT
        transient.append(Lg)
        Sp, Lp = dynamics.update(Sg[-1], Lg[-1])
        done = max(np.abs(Sp - S).max(), np.abs(Lp - L).max()) <= tol * (1 + np.abs(Lp).max())
        S, L = Sp, Lp
        if done:
            break
    Sg = tables.Phi @ S @ PhiT + tables.W
    Lg = tables.Phi_cl @ L @ PclT
    return {"Sigma": Sg, "Lambda": Lg, "Gamma_meas": S + L,
            "Lambda_transient": np.concatenate(transient + [Lg])}


def goal_risk(goal, point, cov):
    """Boole bound on ``P(x ∉ goal)`` for ``x ~ N(point, cov)`` (workspace coordinates).

    Parameters
    ----------
    goal : Polytope
        The goal region.
    point : array_like, shape (d,) or (N, d)
        Mean position(s).
    cov : array_like, shape (d, d) or (N, d, d)
        Position covariance(s).

    Returns
    -------
    float or ndarray
        ``Σ_i Φ(−(g_i − h_iᵀp)/σ_i)`` over the goal's unit faces.
    """
    Hn, gn = goal.unit_faces
    p = np.asarray(point, dtype=float)
    cov = np.asarray(cov, dtype=float)
    s2 = np.einsum("kd,...de,ke->...k", Hn, cov, Hn)
    sig = np.sqrt(np.maximum(s2, 1e-300))
    return quantile_risk((gn - p @ Hn.T) / sig).sum(axis=-1)


def control_spread(control_bounds, K, Lambda):
    """Largest spread ``max_t sqrt(βⱼᵀKΛ(t)Kᵀβⱼ)`` of the feedback along each face of ``U``.

    Parameters
    ----------
    control_bounds : Polytope
        The control set ``U``.
    K : ndarray, shape (m, n)
        The feedback gain.
    Lambda : ndarray, shape (N, n, n)
        Estimate covariances over time.

    Returns
    -------
    ndarray, shape (faces,)
    """
    kb = control_bounds.unit_faces[0] @ K                              # rows βᵀK (sign-free)
    s2 = np.einsum("kn,Nnm,km->Nk", kb, Lambda, kb)
    return np.sqrt(np.maximum(s2, 0.0)).max(axis=0)


def check_control_reachable(problem, K, steady, gain_name):
    """Raise :class:`InfeasibleControlError` when no nominal control keeps the control faces.

    Parameters
    ----------
    problem : Problem
        The problem (control bounds, quantiles, risk mode).
    K : ndarray, shape (m, n)
        The feedback gain.
    steady : dict
        Output of :func:`steady_state` for that gain's model.
    gain_name : str
        How to name the gain in the message.
    """
    Hn, gn = problem.control_bounds.unit_faces
    sig = control_spread(problem.control_bounds, K, steady["Lambda"])
    ctrl = ~problem.state_columns
    if problem.risk == "uniform":
        c = problem.quantiles[ctrl]
    else:
        c = np.full(len(gn), risk_quantile(problem.p_safe / len(gn)))
    res = linprog(np.zeros(Hn.shape[1]), A_ub=Hn, b_ub=gn - c * sig,
                  bounds=[(None, None)] * Hn.shape[1], method="highs")
    if res.status == 2:
        raise InfeasibleControlError(
            f"control_bounds must leave room for the feedback's spread: with {gain_name} the "
            f"steady-state control spreads by σ = {np.array2string(sig, precision=3)} along the "
            f"faces, and with c(δ) = {c.max():.3g} no nominal control keeps every face "
            f"(the tightened set is empty). Widen control_bounds, raise p_safe or use a "
            f"gentler gain."
        )


# --------------------------------------------------------------------------- TOML
_TOP_KEYS = {"system", "start", "obstacles", "goal", "bounds", "control_bounds",
             "velocity_bounds", "p_safe", "settings", "planner"}
_SETTINGS = {"substeps", "risk", "check", "barrier_rate", "gain"}


def load_toml(path):
    """Read a problem (and optional planner settings) from a TOML file.

    The file holds::

        p_safe = 0.1
        [system]            # either a built-in robot ...
        kind = "double_integrator"   # or "single_integrator"; dim, dt, process_noise,
        dt = 0.5                     # measurement_noise are optional
        # ... or the matrices: A, B, G, Q, C, R, dt, position
        [start]
        mean = [5.0, 5.0, 0.0, 0.0]
        Sigma = 0.1                  # a matrix, or a variance meaning variance * I
        [[obstacles]]                # boxes (lo, hi) or polytopes (H, g), any number
        lo = [17.0, 17.0]
        hi = [33.0, 33.0]
        [goal]                       # lo/hi or H/g
        [bounds]                     # lo/hi (the workspace)
        [control_bounds]             # lo/hi or H/g
        [velocity_bounds]            # optional, lo/hi
        [settings]                   # optional: substeps, risk, check, barrier_rate, gain
        [planner]                    # optional: name, mode, time_limit, seed, parameters

    Parameters
    ----------
    path : str or Path
        The file.

    Returns
    -------
    problem : Problem
    planner : dict
        The ``[planner]`` table (empty when absent).

    Raises
    ------
    ProblemFileError
        Naming the key that is missing or wrong.
    """
    from pathlib import Path

    import tomllib

    from .errors import ProblemFileError, SymgbtError
    from .systems import double_integrator, single_integrator

    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ProblemFileError(f"{path}: not valid TOML ({exc}).") from None

    def fail(key, msg):
        raise ProblemFileError(f"{path}: key {key!r}: {msg}")

    unknown = set(data) - _TOP_KEYS
    if unknown:
        fail(sorted(unknown)[0], f"unknown key; expected some of {sorted(_TOP_KEYS)}.")

    def need(table, key, where):
        if key not in table:
            fail(f"{where}.{key}" if where else key, "missing.")
        return table[key]

    def build(key, fn, *args, **kw):
        try:
            return fn(*args, **kw)
        except (SymgbtError, ValueError, TypeError) as exc:
            err = str(exc)
        fail(key, err)

    def polytope(key, table, box_only=False):
        if not isinstance(table, dict):
            fail(key, f"must be a table with lo/hi{'' if box_only else ' or H/g'}; "
                      f"got {type(table).__name__}.")
        extra = set(table) - {"lo", "hi", "H", "g"}
        if extra:
            fail(f"{key}.{sorted(extra)[0]}", "unknown key; expected lo/hi or H/g.")
        if "lo" in table or "hi" in table:
            return build(key, Box, need(table, "lo", key), need(table, "hi", key))
        if box_only:
            fail(key, "must give lo and hi.")
        if "H" in table or "g" in table:
            return build(key, Polytope, need(table, "H", key), need(table, "g", key))
        fail(key, "must give lo and hi (a box) or H and g (a polytope).")

    sysd = need(data, "system", "")
    if not isinstance(sysd, dict):
        fail("system", "must be a table.")
    kind = sysd.get("kind")
    if kind is not None:
        makers = {"single_integrator": single_integrator, "double_integrator": double_integrator}
        if kind not in makers:
            fail("system.kind", f"must be one of {sorted(makers)}; got {kind!r}.")
        extra = set(sysd) - {"kind", "dim", "dt", "process_noise", "measurement_noise", "C"}
        if extra:
            fail(f"system.{sorted(extra)[0]}", "unknown key for a built-in system.")
        args = {k: v for k, v in sysd.items() if k != "kind"}
        system = build("system", makers[kind], **args)
    else:
        mats = {k: need(sysd, k, "system") for k in ("A", "B", "G", "Q", "C", "R", "dt")}
        system = build("system", LinearSystem, **mats, position=sysd.get("position", (0, 1)))
    n = system.n_states
    st = need(data, "start", "")
    if not isinstance(st, dict):
        fail("start", "must be a table with mean and Sigma.")
    extra = set(st) - {"mean", "Sigma", "Lambda"}
    if extra:
        fail(f"start.{sorted(extra)[0]}", "unknown key; expected mean, Sigma, Lambda.")
    mean = need(st, "mean", "start")
    Sig = need(st, "Sigma", "start")
    if np.isscalar(Sig):
        Sig = float(Sig) * np.eye(n)
    Lam = st.get("Lambda")
    if Lam is not None and np.isscalar(Lam):
        Lam = float(Lam) * np.eye(n)
    start = build("start", GaussianBelief, mean, Sig, Lam)
    obs = data.get("obstacles", [])
    if not isinstance(obs, list):
        fail("obstacles", "must be an array of tables ([[obstacles]]).")
    obstacles = [polytope(f"obstacles[{i}]", o) for i, o in enumerate(obs)]
    goal = polytope("goal", need(data, "goal", ""))
    bounds = polytope("bounds", need(data, "bounds", ""), box_only=True)
    ubox = polytope("control_bounds", need(data, "control_bounds", ""))
    vb = data.get("velocity_bounds")
    vel = None if vb is None else polytope("velocity_bounds", vb, box_only=True)
    settings = data.get("settings", {})
    extra = set(settings) - _SETTINGS
    if extra:
        fail(f"settings.{sorted(extra)[0]}", f"unknown key; expected some of {sorted(_SETTINGS)}.")
    p_safe = need(data, "p_safe", "")
    keys = {"InfeasibleStartError": "start", "InvalidGoalError": "goal",
            "InfeasibleControlError": "control_bounds", "ProbabilityError": "p_safe"}
    try:
        prob = Problem(system, start, obstacles, goal, bounds, ubox, p_safe, velocity_bounds=vel,
                       **settings)
    except (SymgbtError, ValueError, TypeError) as exc:
        key, err = keys.get(type(exc).__name__, "settings"), str(exc)
    else:
        key = None
    if key is not None:
        fail(key, err)
    planner = data.get("planner", {})
    if not isinstance(planner, dict):
        fail("planner", "must be a table.")
    return prob, dict(planner)
