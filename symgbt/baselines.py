"""A planner no one will mistake for symgbt's: the deterministic STL planner on the mean.

:func:`stl_milp` plans a temporal task the way mixed-integer STL planners do (Raman et al.,
Belta and Sadraddini): the formula's Boolean semantics on the *nominal mean* at the instants
of a time grid, encoded with big-M constraints and binaries in one mixed-integer linear
program (cvxpy, solved by HiGHS), shortest path in the L1 norm. It knows nothing of the
belief: an atom holds when the mean is in (or out of) its region by ``margin``, obstacles are
avoided by the mean at the grid instants only, nothing is said between them. Its plans are
then run by the same closed loop as symgbt's (the plan's model: the Kalman filter and the
LQR feedback), so that Monte Carlo shows how often a formula satisfied at the mean fails
under the noise that symgbt's chance constraints account for.
"""

from __future__ import annotations

import time
import warnings

import numpy as np

from . import formulas, models
from ._linalg import SparseRows
from ._validation import as_bool, as_nonnegative, as_positive
from .errors import ArgumentTypeError
from .plan import Plan, PlanResult, PlanStatus
from .tasks import TemporalTask

__all__ = ["stl_milp"]

#: The planner's name in its results.
NAME = "stl-milp"


def stl_milp(problem, mode="ct", dense=False, margin=0.0, time_limit=30.0, gap=1e-3):
    """The shortest plan (L1 length of the mean path on the grid) whose nominal mean satisfies
    the problem's temporal task at every instant of a time grid: a mixed-integer linear
    program (cvxpy with HiGHS).

    Parameters
    ----------
    problem : Problem
        A problem with a :class:`symgbt.TemporalTask` and a linear system (the mean must be
        affine in the controls).
    mode : str
        The belief model whose closed loop runs the plan (:data:`symgbt.models.MODES`); its
        check plays no part in the program.
    dense : bool
        Constrain the mean at every check point of the model's grid (``Δt/m`` apart) rather
        than at the measurement instants only: ``m`` times the binaries.
    margin : float
        The clearance of every atom and obstacle, in workspace units (the mean at least this
        far inside a region, or outside it across one face); 0 is the formula at the mean.
    time_limit : float
        Seconds for the solver; at the limit the best plan found is returned.
    gap : float
        The relative optimality gap at which the solver stops.

    Returns
    -------
    PlanResult
        Planner ``"stl-milp"``: ``SOLVED`` with a plan, ``INFEASIBLE`` when the program has no
        solution (no plan satisfies the formula at the mean), ``TIMEOUT`` when the time ran
        out before any plan was found. ``stats`` has the program's size and the solver's time.
    """
    import cvxpy as cp

    if not isinstance(problem.task, TemporalTask):
        raise ArgumentTypeError(f"problem.task must be a TemporalTask (the baseline plans a "
                                f"formula); got {problem.task!r}.", "problem.task")
    dense = as_bool("dense", dense)
    margin = as_nonnegative("margin", margin)
    time_limit = as_positive("time_limit", time_limit)
    gap = as_positive("gap", gap)
    start = time.perf_counter()
    mdl = models.model(problem, mode)
    mdl.require("affine_mean", "problem", "the deterministic STL baseline (a linear system)")
    task, dt = problem.task, problem.system.dt
    N = max(1, int(np.ceil(formulas.horizon(task.formula) / dt - 1e-9)))
    m = problem.system.n_controls
    schedule = None if problem.sensing is None else mdl.schedule(np.zeros((N, m)))
    ab = mdl.affine_belief(N, schedule=schedule)     # the mean's map, exact
    program = _Program(problem, ab, N, dense, margin)
    p = program.build(cp)
    stats = {"intervals": N, "binaries": program.n_binaries, "instants": program.T + 1,
             "build_time": time.perf_counter() - start}
    params = {"mode": mode, "dense": dense, "margin": margin, "time_limit": time_limit,
              "gap": gap}

    def result(status, message, plan=None):
        stats["elapsed"] = time.perf_counter() - start
        return PlanResult(status, plan, np.inf if plan is None else plan.length(), stats, None,
                          NAME, mode, params, problem, message)

    if p is None:                                   # the formula is false on any signal
        return result(PlanStatus.INFEASIBLE, "the formula cannot hold within its horizon")
    try:
        with warnings.catch_warnings():     # at the time limit: the status says so
            warnings.filterwarnings("ignore", "Solution may be inaccurate")
            p.solve(solver=cp.HIGHS, canon_backend=cp.SCIPY_CANON_BACKEND,
                    time_limit=time_limit, mip_rel_gap=gap)
    except cp.error.SolverError as exc:
        return result(PlanStatus.TIMEOUT, f"the solver failed: {exc}")
    stats["solve_time"] = time.perf_counter() - start - stats["build_time"]
    if p.status in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE):
        return result(PlanStatus.INFEASIBLE, "no plan satisfies the formula at the mean (the "
                      "program is infeasible)")
    controls = program.controls
    if controls is None:
        return result(PlanStatus.TIMEOUT, f"no plan found in {time_limit:g} s ({p.status})")
    stats["objective"] = float(p.value)
    return result(PlanStatus.SOLVED, "optimal within the gap" if p.status == cp.OPTIMAL else
                  f"the best plan found ({p.status})",
                  Plan.from_controls(problem, controls, mode=mode))


class _Program:
    """The mixed-integer program of a formula on the mean at the instants ``t_j = j h``, in
    matrix form: rows ``a·v >= b`` over one vector ``v`` of the controls, the states at the
    interval ends, the L1 steps, the formula's values (continuous in [0, 1]) and the atoms'
    binaries (made when the formula first reads an atom at an instant).

    A formula's value at an instant is ``True``, ``False`` or a linear expression that is
    positive only where the formula holds: an atom's binary (or the sum of a region's face
    binaries for ``!A``), a conjunction ``z ≤`` each operand, a disjunction ``z ≤`` their sum.
    Negation stands on atoms only, so these one-sided bounds are the semantics."""

    def __init__(self, problem, ab, N, dense, margin):
        self.problem, self.ab, self.N, self.margin = problem, ab, N, margin
        self.P = ab.Phi_j.shape[1] if dense else 1       # instants per interval
        self.T = N * self.P
        self.h = problem.system.dt / self.P
        lo, hi = problem.bounds.lo, problem.bounds.hi
        self._corners = np.array(np.meshgrid(*zip(lo, hi))).reshape(len(lo), -1).T
        self.rows = SparseRows()
        self.m = ab.Psi.shape[2]
        self.d = len(problem.system.position)
        n = ab.Phi.shape[1]
        self._x0 = N * self.m                             # controls, states, L1 steps
        self._y0 = self._x0 + (N + 1) * n
        self.size = self._y0 + self.T * self.d
        self.binary = []                                  # columns of the binaries

    def _new(self, k, binary=False):
        cols = np.arange(self.size, self.size + k)
        self.size += k
        if binary:
            self.binary.append(cols)
        return cols

    @property
    def n_binaries(self):
        """The program's binary variables."""
        return sum(len(c) for c in self.binary)

    def _affine(self, M, coef, rhs, extra_cols=None, extra_vals=None):
        """Rows ``coef · (c + V v[cols]) + extra >= rhs`` of an affine map ``M = (c, cols, V)``
        (``c`` (R,), ``V`` (R, w) over the columns ``cols`` (w,))."""
        c, cols, V = M
        cols = np.tile(cols, (len(c), 1))
        vals = coef * V
        if extra_cols is not None:
            cols = np.hstack([cols, extra_cols])
            vals = np.hstack([vals, extra_vals])
        self.rows.add(cols, vals, np.asarray(rhs, float) - coef * c)

    # ------------------------------------------------------------ the mean
    def _positions(self):
        """The dynamics' rows (each ``x_{i+1} = Φ_i x_i + Ψ_i u_i + φ_i`` as two inequalities)
        and the mean position at every instant as an affine map of ``(x_i, u_i)``."""
        ab, N, P, m = self.ab, self.N, self.P, self.m
        n = ab.Phi.shape[1]
        pos = list(self.problem.system.position)
        u = lambda i: np.arange(i * m, (i + 1) * m)                     # noqa: E731
        x = lambda i: self._x0 + np.arange(i * n, (i + 1) * n)          # noqa: E731
        eye = np.eye(n)
        start = (-ab.start, x(0), eye)                    # x_0 − start = 0
        for s in (1.0, -1.0):
            self._affine(start, s, np.zeros(n))
        points = []
        for i in range(N):
            cols = np.concatenate([x(i), u(i)])
            step = (ab.offset[i], np.concatenate([cols, x(i + 1)]),
                    np.hstack([ab.Phi[i], ab.Psi[i], -eye]))
            for s in (1.0, -1.0):
                self._affine(step, s, np.zeros(n))
            for j in range(P):
                if j == 0:
                    points.append((np.zeros(len(pos)), x(i)[pos], np.eye(len(pos))))
                else:
                    points.append((ab.offset_j[i, j][pos], cols,
                                   np.hstack([ab.Phi_j[i, j], ab.Psi_j[i, j]])[pos]))
        points.append((np.zeros(len(pos)), x(N)[pos], np.eye(len(pos))))
        return points

    def _world(self, points):
        """The workspace, control and velocity bounds on the mean and the nominal control,
        and the L1 steps ``y ≥ ±(p_{t+1} − p_t)``."""
        p, d, m, n = self.problem, self.d, self.m, self.ab.Phi.shape[1]
        for pt in points:
            self._affine(pt, 1.0, p.bounds.lo)
            self._affine(pt, -1.0, -p.bounds.hi)
        Hu, gu = p.control_bounds.unit_faces
        for i in range(self.N):                          # -Hu u_i >= -gu
            self._affine((np.zeros(len(gu)), np.arange(i * m, (i + 1) * m), Hu), -1.0, -gu)
        if p.velocity_bounds is not None:
            vel = list(p.system.velocity)
            for i in range(self.N + 1):
                v = (np.zeros(len(vel)), self._x0 + i * n + np.array(vel), np.eye(len(vel)))
                self._affine(v, 1.0, p.velocity_bounds.lo)
                self._affine(v, -1.0, -p.velocity_bounds.hi)
        for t in range(self.T):                          # y_t − sign (p_{t+1} − p_t) >= 0
            (c0, k0, V0), (c1, k1, V1) = points[t], points[t + 1]
            diff = (c1 - c0, np.concatenate([k1, k0]), np.hstack([V1, -V0]))
            y = self._y0 + t * d + np.arange(d)[:, None]
            for sign in (1.0, -1.0):
                self._affine(diff, -sign, np.zeros(d), y, np.ones((d, 1)))

    # ------------------------------------------------------------ atoms
    def _region(self, Pm, H, g, instants, inside):
        """Binaries of a region at ``instants``: one an instant inside (every face holds by
        ``margin``), one a face outside (the face's far side by ``margin``). Returns the
        atom's value at each instant."""
        e = self._corners @ H.T - g                       # a·p − g over the workspace
        F = len(g)
        big = np.maximum(e.max(axis=0) + self.margin, 0.0) if inside else \
            np.maximum(self.margin - e.min(axis=0), 0.0)
        out = []
        for t in instants:
            c, cols, V = Pm[t]
            A = (H @ c, cols, H @ V)                      # a·p as a map
            if inside:                   # g − margin + big(1 − w) − a·p >= 0
                w = self._new(1, binary=True)
                self._affine(A, -1.0, -(g - self.margin + big), np.tile(w, (F, 1)),
                             -big[:, None])
                out.append((w, np.ones(1)))
            else:                        # a·p − g − margin + big(1 − w) >= 0
                w = self._new(F, binary=True)
                self._affine(A, 1.0, g + self.margin - big, w[:, None], -big[:, None])
                out.append((w, np.ones(F)))
        return out

    # ------------------------------------------------------------ the formula
    def _junction(self, vals, every):
        """The value of all (``every``) or any of ``vals``: ``True``/``False`` when decided,
        else a new ``z ∈ [0, 1]`` with ``z ≤`` each value, or ``z ≤`` their sum."""
        decided = every is False
        if any(v is decided for v in vals):
            return decided
        vals = [v for v in vals if v is not (not decided)]
        if not vals:
            return not decided
        if len(vals) == 1:
            return vals[0]
        z = self._new(1)
        self.rows.add(z[None], -np.ones((1, 1)), [-1.0])          # z <= 1
        if every:
            for cols, coef in vals:                               # v − z >= 0
                self.rows.add(np.append(cols, z)[None], np.append(coef, -1.0)[None], [0.0])
        else:                                                     # Σ v − z >= 0
            cols = np.concatenate([c for c, _ in vals] + [z])
            coef = np.concatenate([c for _, c in vals] + [[-1.0]])
            self.rows.add(cols[None], coef[None], [0.0])
        return z, np.ones(1)

    def _value(self, f, t):
        """The formula's value at instant ``t`` (discrete-time semantics of
        :func:`symgbt.stl.satisfied`: false past the last instant)."""
        key = (f, t)
        if key in self._memo:
            return self._memo[key]
        if t > self.T:
            out = False
        elif f == formulas.TRUE or f == formulas.FALSE:
            out = f == formulas.TRUE
        elif isinstance(f, formulas.Atom):            # its binaries, made when first read
            H, g = self.problem.task.regions[f.name].unit_faces
            out = self._region(self._Pm, H, g, [t], f.inside)[0]
        elif isinstance(f, formulas.And | formulas.Or):
            out = self._junction([self._value(g, t) for g in f.args],
                                 isinstance(f, formulas.And))
        elif isinstance(f, formulas.Eventually | formulas.Always):
            ia, ib = formulas.window_steps(f.a, f.b, self.h)
            out = self._junction([self._value(f.arg, t + k) for k in range(ia, ib + 1)],
                                 isinstance(f, formulas.Always))
        else:                                               # Until
            ia, ib = formulas.window_steps(f.a, f.b, self.h)
            out = self._junction(
                [self._junction([self._value(f.left, t + i) for i in range(k)]
                                + [self._value(f.right, t + k)], True)
                 for k in range(ia, ib + 1)], False)
        self._memo[key] = out
        return out

    def build(self, cp):
        """The program (None when the formula is false whatever the mean does); its first
        ``N m`` entries of the continuous variable are the controls (:attr:`controls` after
        the solve)."""
        task = self.problem.task
        Pm = self._positions()
        self._world(Pm)
        every = range(self.T + 1)
        for o in self.problem.obstacles:                   # the mean avoids them at every instant
            H, g = o.unit_faces
            for cols, coef in self._region(Pm, H, g, every, inside=False):
                self.rows.add(cols[None], coef[None], [1.0])
        self._Pm, self._memo = Pm, {}
        root = self._value(task.formula, 0)
        if root is False:
            return None
        if root is not True:
            cols, coef = root
            self.rows.add(cols[None], coef[None], [1.0])
        A, b = self.rows.matrix(self.size)
        binary = np.concatenate(self.binary) if self.binary else np.zeros(0, int)
        cont = np.setdiff1d(np.arange(self.size), binary)
        A = A.tocsc()
        v = cp.Variable(len(cont))
        w = cp.Variable(len(binary), boolean=True) if len(binary) else None
        lhs = A[:, cont] @ v + (A[:, binary] @ w if w is not None else 0)
        cons = [lhs >= b, v[self._y0:] >= 0]             # the steps and the values >= 0
        self._v = v
        return cp.Problem(cp.Minimize(cp.sum(v[self._y0:self._y0 + self.T * self.d])), cons)

    @property
    def controls(self):
        """The controls of the solution, (N, m), or None."""
        if self._v.value is None:
            return None
        return np.asarray(self._v.value[: self.N * self.m]).reshape(self.N, self.m)
