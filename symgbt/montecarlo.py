"""Monte-Carlo simulation of the true closed loop, and what it says about a plan.

The protocol of design.md §5. Each rollout draws the true initial state from the start
belief and simulates the true SDE ``dx = (Ax + Bu)dt + G dw`` exactly over fine steps
``h = Δt / M``, with an online Kalman filter updated at every ``t_k`` with a sampled
measurement ``z = Cx + v`` and the controller the plan's planner assumed:

* CT: ``u(t) = ǔ_k − K (x̂(t) − x̌(t))`` on the continuously predicted estimate;
* DT: ``u_k = ǔ_k − K_d (x̂_k − x̌_k)`` computed at ``t_k`` after the update and held.

The simulation runs in error coordinates, which are exact for linear systems: the
estimation error ``e = x − x̂`` obeys ``de = Ae dt + G dw`` (the control cancels) and jumps
to ``(I − LC)e − Lv`` at a measurement; the deviation ``d = x̂ − x̌`` of the estimate from the
nominal obeys ``ḋ = (A − BK)d`` (CT) or ``d(t_k + τ) = (Φ(τ) − Ψ(τ)K_d) d_k`` (DT) and jumps by
``L(Ce + v)``; the state is ``x = x̌ + d + e``. The filter's gain ``L_k`` comes from its own
covariance recursion, run here independently of the plan's belief.

At every fine step the simulator records collisions (inside an obstacle, outside the
workspace or the velocity bounds) and controls outside ``U`` (at a measurement time both the
control before and after the update). Rollouts are vectorised and processed in chunks, so
memory stays bounded whatever their number.
"""

from __future__ import annotations

import dataclasses
import numbers

import numpy as np
from scipy.linalg import expm
from scipy.stats import beta as beta_dist

from ._linalg import exact_flow, sqrt_psd, symmetrize
from .geometry import Box
from .plan import Plan
from .problem import Problem

__all__ = ["evaluate", "MonteCarloReport", "clopper_pearson_upper", "paper_tables", "PaperTables",
           "PAPER_TABLE2", "PAPER_TABLE3"]

KINDS = ("obstacle", "workspace", "velocity", "control")


def clopper_pearson_upper(k, n, confidence=0.95):
    """One-sided Clopper–Pearson upper confidence bound of a binomial proportion.

    Parameters
    ----------
    k : int or array_like
        Successes (here: rollouts violating).
    n : int
        Trials.
    confidence : float
        Confidence level in (0, 1).

    Returns
    -------
    float or ndarray
    """
    k = np.asarray(k, dtype=float)
    up = beta_dist.ppf(confidence, k + 1, n - k)
    return np.where(k >= n, 1.0, up)


class MonteCarloReport:
    """What the Monte-Carlo simulation of one plan measured.

    Attributes
    ----------
    success_probability : float
        Fraction of rollouts with no violation at any fine step and the final state in
        the goal.
    collision_free_probability : float
        Fraction with no state violation at any fine step.
    goal_probability : float
        Fraction whose final state is in the goal.
    control_ok_probability : float
        Fraction whose control stayed in ``U`` at every fine step.
    times : ndarray, shape (K M + 1,)
        Fine time grid.
    violation_probability : ndarray, shape (K M + 1,)
        ``p̂(t) = p̂_state(t) + p̂_control(t)`` (the paper's sum).
    violation_by_kind : dict of str to ndarray
        Per-instant fraction of rollouts violating each kind of constraint.
    max_violation_probability : float
        ``max_t p̂(t)``.
    max_violation_upper : float
        Clopper–Pearson upper bound (at ``confidence``) of ``p̂`` at its maximum: the sum of
        the bounds of its state and control parts.
    chance_constraint_satisfied : bool
        ``max p̂ <= P_safe``.
    grid_times : ndarray
        The plan's belief grid (CT: dense, DT: measurement times).
    mean : ndarray
        Empirical mean of the true state at ``grid_times`` (to compare with the belief's).
    cov : ndarray
        Empirical covariance of the true state at ``grid_times`` (to compare with ``Γ``).
    Sigma_hat : ndarray
        Empirical covariance of the estimation error at ``grid_times`` (after the update at
        measurement times; to compare with ``Σ``).
    Lambda_hat : ndarray
        Empirical covariance of the estimate around the nominal (to compare with ``Λ``).
    samples : ndarray, shape (n_samples, K M + 1, d)
        Positions of the first rollouts, for plotting.
    """

    _FIELDS = frozenset({
        "n_rollouts", "seed", "fine_steps", "mode", "p_safe", "confidence",
        "success_probability", "collision_free_probability", "goal_probability",
        "control_ok_probability", "times", "violation_probability", "violation_by_kind",
        "max_violation_probability", "max_violation_time", "max_violation_upper",
        "chance_constraint_satisfied", "grid_times", "mean", "cov", "Sigma_hat",
        "Lambda_hat", "samples", "_state_counts", "_control_counts"})

    def __init__(self, **fields):
        unknown = set(fields) - self._FIELDS
        if unknown:
            raise TypeError(f"MonteCarloReport got unknown fields {sorted(unknown)}.")
        self.__dict__.update(fields)

    @property
    def violation_upper(self):
        """Clopper–Pearson upper bound of ``p̂(t)`` at every instant."""
        n, c = self.n_rollouts, self.confidence
        return (clopper_pearson_upper(self._state_counts, n, c)
                + clopper_pearson_upper(self._control_counts, n, c))

    def to_dict(self):
        """Plain-data summary (scalars and the per-instant probabilities)."""
        return {
            "n_rollouts": self.n_rollouts, "seed": self.seed, "fine_steps": self.fine_steps,
            "mode": self.mode, "p_safe": self.p_safe,
            "success_probability": self.success_probability,
            "collision_free_probability": self.collision_free_probability,
            "goal_probability": self.goal_probability,
            "control_ok_probability": self.control_ok_probability,
            "max_violation_probability": self.max_violation_probability,
            "max_violation_upper": self.max_violation_upper,
            "max_violation_time": self.max_violation_time,
            "chance_constraint_satisfied": self.chance_constraint_satisfied,
            "times": self.times.tolist(),
            "violation_probability": self.violation_probability.tolist(),
            "violation_by_kind": {k: v.tolist() for k, v in self.violation_by_kind.items()},
        }

    def plot(self, ax=None):
        """Draw ``p̂(t)`` by kind and in total against ``P_safe``.

        Parameters
        ----------
        ax : matplotlib Axes, optional
            Where to draw; a new figure when None.

        Returns
        -------
        list of matplotlib artists
        """
        if ax is None:
            import matplotlib.pyplot as plt

            ax = plt.figure(figsize=(7, 4)).add_subplot()
        arts = []
        for kind, p in self.violation_by_kind.items():
            if np.any(p > 0):
                arts += ax.plot(self.times, p, lw=0.8, label=kind)
        arts += ax.plot(self.times, self.violation_probability, "k-", lw=1.4,
                        label="p̂(t) = p̂_state + p̂_control")
        arts.append(ax.axhline(self.p_safe, color="C3", ls="--", lw=1,
                               label=f"P_safe = {self.p_safe:g}"))
        ax.set(xlabel="time (s)", ylabel="violation probability",
               title=f"{self.mode.upper()} plan, {self.n_rollouts} rollouts: "
                     f"success {self.success_probability:.3f}")
        ax.legend(fontsize=8)
        return arts

    def plot_rollouts(self, problem, ax=None):
        """Draw the sampled rollouts in the workspace with the obstacles and the goal.

        Parameters
        ----------
        problem : Problem
            The problem (obstacles, goal, workspace).
        ax : matplotlib Axes, optional
            Where to draw; a new figure when None.

        Returns
        -------
        list of matplotlib artists
        """
        from matplotlib.patches import Polygon

        if ax is None:
            import matplotlib.pyplot as plt

            ax = plt.figure(figsize=(5, 5)).add_subplot()
        arts = []
        for o in problem.obstacles:
            arts.append(ax.add_patch(Polygon(o.vertices(), color="0.35")))
        arts.append(ax.add_patch(Polygon(problem.goal.vertices(), color="C2", alpha=0.3)))
        for s in self.samples:
            arts += ax.plot(s[:, 0], s[:, 1], lw=0.5, alpha=0.6)
        lo, hi = problem.bounds.lo, problem.bounds.hi
        ax.set(xlim=(lo[0], hi[0]), ylim=(lo[1], hi[1]), aspect="equal")
        return arts

    def __repr__(self):
        return (f"MonteCarloReport({self.mode}, n={self.n_rollouts}, "
                f"success={self.success_probability:.4f}, "
                f"max_violation={self.max_violation_probability:.4f} "
                f"(upper {self.max_violation_upper:.4f}), "
                f"satisfied={self.chance_constraint_satisfied})")


class _Checks:
    """Vectorised membership tests of the problem's sets."""

    def __init__(self, problem):
        s = problem.system
        self.pos = list(s.position)
        self.vel = list(s.velocity) if problem.velocity_bounds is not None else []
        boxes = [o for o in problem.obstacles if isinstance(o, Box)]
        self.box_lo = np.array([b.lo for b in boxes]).reshape(len(boxes), len(self.pos))
        self.box_hi = np.array([b.hi for b in boxes]).reshape(len(boxes), len(self.pos))
        self.polys = [o.unit_faces for o in problem.obstacles if not isinstance(o, Box)]
        self.ws = problem.bounds
        self.vb = problem.velocity_bounds
        self.UH, self.Ug = problem.control_bounds.unit_faces
        self.GH, self.Gg = problem.goal.unit_faces

    def obstacle(self, p):
        hit = np.zeros(p.shape[0], dtype=bool)
        if self.box_lo.shape[0]:
            inside = (p[:, None, :] >= self.box_lo) & (p[:, None, :] <= self.box_hi)
            hit |= inside.all(axis=2).any(axis=1)
        for H, g in self.polys:
            hit |= (p @ H.T <= g).all(axis=1)
        return hit

    def workspace(self, p):
        return ((p < self.ws.lo) | (p > self.ws.hi)).any(axis=1)

    def velocity(self, v):
        return ((v < self.vb.lo) | (v > self.vb.hi)).any(axis=1)

    def control(self, u):
        return (u @ self.UH.T > self.Ug).any(axis=1)

    def goal(self, p):
        return (p @ self.GH.T <= self.Gg).all(axis=1)


def evaluate(problem, plan, n_rollouts=1000, seed=0, fine_steps=None, chunk_size=2000,
             n_samples=20, confidence=0.95):
    """Simulate the true closed loop of ``plan`` and report what it measured.

    Parameters
    ----------
    problem : Problem
        The problem the plan solves (sets, noise, start belief).
    plan : Plan
        The plan (its mode decides the controller).
    n_rollouts : int
        Number of rollouts (the paper's tables use 5000).
    seed : int or numpy.random.Generator
        Randomness of the rollouts; the same seed gives the same report.
    fine_steps : int, optional
        Fine steps ``M`` per measurement interval, a multiple of the plan's sub-steps ``m``;
        ``4 m`` by default (the protocol asks for ``M >= 4m``).
    chunk_size : int
        Rollouts simulated at once (bounds the memory).
    n_samples : int
        Rollouts whose positions are kept for plotting.
    confidence : float
        Level of the Clopper–Pearson bounds.

    Returns
    -------
    MonteCarloReport
    """
    if not isinstance(problem, Problem):
        raise TypeError(f"problem must be a Problem; got {type(problem).__name__}.")
    if not isinstance(plan, Plan):
        raise TypeError(f"plan must be a Plan; got {type(plan).__name__}.")
    if plan.system != problem.system:
        raise ValueError("plan must be a plan for problem.system; got a plan of another system.")
    n_rollouts = _positive_int("n_rollouts", n_rollouts)
    chunk_size = _positive_int("chunk_size", chunk_size)
    m = plan.substeps
    M = 4 * m if fine_steps is None else _positive_int("fine_steps", fine_steps)
    if M % m:
        raise ValueError(f"fine_steps must be a multiple of the plan's substeps m = {m}; "
                         f"got {M}.")
    if not isinstance(n_samples, numbers.Integral) or n_samples < 0:
        raise ValueError(f"n_samples must be an integer >= 0; got {n_samples!r}.")
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must lie in (0, 1); got {confidence!r}.")
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    sim = _Simulator(problem, plan, M)
    acc = sim.accumulators(n_samples)
    done = 0
    while done < n_rollouts:
        c = min(chunk_size, n_rollouts - done)
        sim.run(c, rng, acc, keep=max(0, min(n_samples - done, c)))
        done += c
    return sim.report(acc, n_rollouts, seed, confidence)


def _positive_int(name, v):
    if not isinstance(v, numbers.Integral) or isinstance(v, bool) or v < 1:
        raise ValueError(f"{name} must be a positive integer; got {v!r}.")
    return int(v)


class _Simulator:
    def __init__(self, problem, plan, M):
        s = problem.system
        self.problem, self.plan, self.M = problem, plan, M
        self.dt = s.dt
        h = s.dt / M
        self.h = h
        n = s.n_states
        self.U = plan.controls
        self.K_int = self.U.shape[0]
        self.K = plan.gain
        Phi, Psi, W = exact_flow(s.A, s.B, s.process_noise, h)
        self.PhiT = Phi.T.copy()
        self.noiseT = sqrt_psd(W).T.copy()               # W = R Rᵀ, R symmetric
        self.ct = plan.mode == "ct"
        if self.ct:
            self.PclT = expm((s.A - s.B @ self.K) * h).T.copy()
        else:
            self.D = np.empty((M + 1, n, n))             # Φ(τ_j) − Ψ(τ_j) K_d
            for j in range(M + 1):
                P, Q, _ = exact_flow(s.A, s.B, np.zeros((n, n)), j * h)
                self.D[j] = P - Q @ self.K
            self.DT = np.swapaxes(self.D, 1, 2).copy()
        # nominal on the fine grid
        steps = self.K_int * M
        xn = np.empty((steps + 1, n))
        xn[0] = problem.start.mean
        for k in range(self.K_int):
            for j in range(M):
                i = k * M + j
                xn[i + 1] = Phi @ xn[i] + Psi @ self.U[k]
        self.xn = xn
        # the filter's own covariance recursion and gains
        PhiD, _, WD = exact_flow(s.A, s.B, s.process_noise, s.dt)
        P = problem.start.Sigma.copy()
        self.LT = []
        C, R = s.C, s.R
        for _ in range(self.K_int):
            P = symmetrize(PhiD @ P @ PhiD.T + WD)
            S = C @ P @ C.T + R
            L = np.linalg.solve(S, C @ P).T
            IL = np.eye(n) - L @ C
            P = symmetrize(IL @ P @ IL.T + L @ R @ L.T)
            self.LT.append(L.T.copy())
        self.CT = C.T.copy()
        self.Rroot = sqrt_psd(R).T.copy()
        self.chk = _Checks(problem)
        self.stride = M // plan.substeps if self.ct else M
        self.grid = np.arange(0, steps + 1, self.stride)
        self.steps = steps

    def accumulators(self, n_samples):
        n, steps, G = self.problem.system.n_states, self.steps, len(self.grid)
        d = len(self.chk.pos)
        return {
            "state": np.zeros(steps + 1, dtype=np.int64),
            **{k: np.zeros(steps + 1, dtype=np.int64) for k in KINDS},
            "success": 0, "free": 0, "goal": 0, "ctrl_ok": 0,
            "sx": np.zeros((G, n)), "sxx": np.zeros((G, n, n)),
            "se": np.zeros((G, n)), "see": np.zeros((G, n, n)),
            "sd": np.zeros((G, n)), "sdd": np.zeros((G, n, n)),
            "samples": np.zeros((n_samples, steps + 1, d)), "kept": 0,
        }

    def run(self, c, rng, acc, keep):
        s = self.problem.system
        n = s.n_states
        chk, M, xn, U = self.chk, self.M, self.xn, self.U
        b0 = self.problem.start
        e = rng.standard_normal((c, n)) @ sqrt_psd(b0.Sigma)
        d = rng.standard_normal((c, n)) @ sqrt_psd(b0.Lambda)
        bad_state = np.zeros(c, dtype=bool)
        bad_ctrl = np.zeros(c, dtype=bool)
        pos, vel = chk.pos, chk.vel
        g = 0

        def record(i, x, ctrl_bad):
            p = x[:, pos]
            ob = chk.obstacle(p)
            ws = chk.workspace(p)
            st = ob | ws
            acc["obstacle"][i] += np.count_nonzero(ob)
            acc["workspace"][i] += np.count_nonzero(ws)
            if vel:
                vb = chk.velocity(x[:, vel])
                acc["velocity"][i] += np.count_nonzero(vb)
                st |= vb
            acc["state"][i] += np.count_nonzero(st)
            acc["control"][i] += np.count_nonzero(ctrl_bad)
            np.logical_or(bad_state, st, out=bad_state)
            np.logical_or(bad_ctrl, ctrl_bad, out=bad_ctrl)
            if keep:
                acc["samples"][acc["kept"]:acc["kept"] + keep, i] = p[:keep]

        def moments(x, e, d):
            nonlocal g
            acc["sx"][g] += x.sum(axis=0)
            acc["sxx"][g] += x.T @ x
            acc["se"][g] += e.sum(axis=0)
            acc["see"][g] += e.T @ e
            acc["sd"][g] += d.sum(axis=0)
            acc["sdd"][g] += d.T @ d
            g += 1

        Kt = self.K.T
        x = xn[0] + d + e
        u = U[0] - d @ Kt
        record(0, x, chk.control(u))
        moments(x, e, d)
        for k in range(self.K_int):
            uk = U[k]
            if not self.ct:
                dk = d
                held_bad = chk.control(uk - dk @ Kt)
            for j in range(1, M + 1):
                i = k * M + j
                e = e @ self.PhiT + rng.standard_normal((c, n)) @ self.noiseT
                if self.ct:
                    d = d @ self.PclT
                    ctrl_bad = chk.control(uk - d @ Kt)
                else:
                    d = dk @ self.DT[j]
                    ctrl_bad = held_bad
                x = xn[i] + d + e
                if j == M:
                    y = e @ self.CT + rng.standard_normal((c, self.CT.shape[1])) @ self.Rroot
                    Ly = y @ self.LT[k]
                    e = e - Ly
                    d = d + Ly
                    if k + 1 < self.K_int:  # the control after the update applies from t_k
                        ctrl_bad = ctrl_bad | chk.control(U[k + 1] - d @ Kt)
                record(i, x, ctrl_bad)
                if i % self.stride == 0:
                    moments(x, e, d)
        in_goal = chk.goal(x[:, pos])
        acc["success"] += int(np.count_nonzero(~bad_state & ~bad_ctrl & in_goal))
        acc["free"] += int(np.count_nonzero(~bad_state))
        acc["goal"] += int(np.count_nonzero(in_goal))
        acc["ctrl_ok"] += int(np.count_nonzero(~bad_ctrl))
        acc["kept"] += keep

    def report(self, acc, N, seed, confidence):
        times = np.arange(self.steps + 1) * self.h
        # measurement times exactly
        times[:: self.M] = np.arange(self.K_int + 1) * self.dt
        p_state = acc["state"] / N
        p_ctrl = acc["control"] / N
        p = p_state + p_ctrl
        i = int(np.argmax(p))
        upper = float(clopper_pearson_upper(acc["state"][i], N, confidence)
                      + clopper_pearson_upper(acc["control"][i], N, confidence))

        def cov(s1, s2):
            mu = acc[s1] / N
            return mu, (acc[s2] - N * np.einsum("gi,gj->gij", mu, mu)) / (N - 1)

        mean, C = cov("sx", "sxx")
        _, Se = cov("se", "see")
        _, Sd = cov("sd", "sdd")
        rep = MonteCarloReport(
            n_rollouts=N, seed=seed if not isinstance(seed, np.random.Generator) else None,
            fine_steps=self.M, mode=self.plan.mode, p_safe=self.problem.p_safe,
            confidence=confidence,
            success_probability=acc["success"] / N,
            collision_free_probability=acc["free"] / N,
            goal_probability=acc["goal"] / N,
            control_ok_probability=acc["ctrl_ok"] / N,
            times=times, violation_probability=p,
            violation_by_kind={k: acc[k] / N for k in KINDS},
            max_violation_probability=float(p[i]), max_violation_time=float(times[i]),
            max_violation_upper=upper,
            chance_constraint_satisfied=bool(p[i] <= self.problem.p_safe),
            grid_times=times[self.grid], mean=mean, cov=C, Sigma_hat=Se, Lambda_hat=Sd,
            samples=acc["samples"][: acc["kept"]],
            _state_counts=acc["state"], _control_counts=acc["control"],
        )
        return rep



# --------------------------------------------------------------------------- paper tables
#: The paper's Table II (probability of avoiding obstacles and reaching the goal).
PAPER_TABLE2 = {
    "CT-RRT": {"env3": 1.00, "env4": 1.00, "env5": 1.00, "env6": 0.95},
    "DT-RRT": {"env3": 0.65, "env4": 0.31, "env5": 0.15, "env6": 0.06},
    "CT-SST": {"env3": 1.00, "env4": 1.00, "env5": 1.00, "env6": 0.94},
    "DT-SST": {"env3": 0.63, "env4": 0.22, "env5": 0.12, "env6": 0.05},
}
#: The paper's Table III (fraction of plans whose chance constraint held).
PAPER_TABLE3 = {
    "CT-RRT": {"env3": 1.00, "env4": 0.98, "env5": 0.97, "env6": 0.91},
    "DT-RRT": {"env3": 0.61, "env4": 0.14, "env5": 0.04, "env6": 0.00},
    "CT-SST": {"env3": 1.00, "env4": 0.98, "env5": 0.96, "env6": 0.92},
    "DT-SST": {"env3": 0.59, "env4": 0.11, "env5": 0.03, "env6": 0.00},
}
class PaperTables:
    """The paper's Tables II and III as measured here, beside the paper's numbers.

    Parameters
    ----------
    rows : list of dict
        One record per plan (planning outcome and Monte-Carlo figures).
    settings : dict
        The run's settings (``envs`` at least).

    Attributes
    ----------
    table2, table3 : dict
        ``{(system, algorithm): {env: value}}``: mean success probability, and the fraction
        of plans whose chance constraint held.
    solved : dict
        ``{(system, algorithm): {env: [solved, attempted]}}``.
    """

    def __init__(self, rows, settings):
        self.rows, self.settings = rows, settings
        self.table2, self.table3, self.solved = {}, {}, {}
        for r in rows:
            key = (r["system"], f"{r['mode'].upper()}-{r['planner'].upper()}")
            self.solved.setdefault(key, {}).setdefault(r["env"], [0, 0])
            self.solved[key][r["env"]][1] += 1
            if not r["solved"]:
                continue
            self.solved[key][r["env"]][0] += 1
            self.table2.setdefault(key, {}).setdefault(r["env"], []).append(r["success"])
            self.table3.setdefault(key, {}).setdefault(r["env"], []).append(r["satisfied"])
        for t in (self.table2, self.table3):
            for key in t:
                t[key] = {e: float(np.mean(v)) for e, v in t[key].items()}

    def markdown(self):
        """Both tables as markdown: measured value, then the paper's in parentheses.

        Returns
        -------
        str
        """
        envs = list(self.settings["envs"])
        out = []
        for title, table, paper in (
                ("Table II: probability of avoiding obstacles and reaching the goal",
                 self.table2, PAPER_TABLE2),
                ("Table III: fraction of plans whose chance constraint held",
                 self.table3, PAPER_TABLE3)):
            out.append(f"**{title}** (measured; paper in parentheses)\n")
            out.append("| system | algorithm | " + " | ".join(envs) + " |")
            out.append("|---|---|" + "---|" * len(envs))
            for key in sorted(table):
                system, algo = key
                cells = []
                for e in envs:
                    v = table[key].get(e)
                    ref = paper.get(algo, {}).get(e)
                    ns, nt = self.solved[key].get(e, [0, 0])
                    txt = "—" if v is None else f"{v:.2f}"
                    if ref is not None:
                        txt += f" ({ref:.2f})"
                    if ns < nt:
                        txt += f" [{ns}/{nt} solved]"
                    cells.append(txt)
                out.append(f"| {system} | {algo} | " + " | ".join(cells) + " |")
            out.append("")
        return "\n".join(out)

    def to_dict(self):
        """Plain data: settings, both tables, the paper's tables and every row."""
        key = lambda k: f"{k[0]} {k[1]}"  # noqa: E731
        return {"settings": self.settings,
                "table2": {key(k): v for k, v in self.table2.items()},
                "table3": {key(k): v for k, v in self.table3.items()},
                "solved": {key(k): v for k, v in self.solved.items()},
                "paper_table2": PAPER_TABLE2, "paper_table3": PAPER_TABLE3,
                "rows": self.rows}


def paper_tables(envs=("env3", "env4", "env5", "env6"),
                 systems=("single_integrator", "double_integrator"), modes=("ct", "dt"),
                 planners=("rrt", "sst"), n_plans=10, n_rollouts=500, sst_time=1.0,
                 fine_steps=None, seed=0, workers=1, callback=None):
    """The paper's experiment (section V.C–D): plan, simulate, tabulate.

    For every environment, system, mode and planner: ``n_plans`` plans (seeds spawned from
    ``seed``), each simulated with ``n_rollouts`` rollouts. RRT stops at its first solution
    (within 30 s single / 60 s double integrator); SST runs ``sst_time`` seconds or to its
    first solution. The paper used 100 plans × 5000 rollouts.

    Parameters
    ----------
    envs : sequence of str
        Suite environments (the paper's tables use env3–env6).
    systems : sequence of str
        ``"single_integrator"`` and/or ``"double_integrator"``.
    modes : sequence of str
        ``"ct"`` and/or ``"dt"``.
    planners : sequence of str
        ``"rrt"`` and/or ``"sst"``.
    n_plans : int
        Plans per cell.
    n_rollouts : int
        Rollouts per plan.
    sst_time : float
        SST's planning budget in seconds.
    fine_steps : int, optional
        Fine steps per interval (``4 m`` by default).
    seed : int
        Root seed; plan ``i`` of every cell uses the ``i``-th spawned child.
    workers : int
        Processes to spread the plans over (1: in this process).
    callback : callable, optional
        ``callback(done, total)`` after each plan.

    Returns
    -------
    PaperTables
    """
    n_plans = _positive_int("n_plans", n_plans)
    n_rollouts = _positive_int("n_rollouts", n_rollouts)
    workers = _positive_int("workers", workers)
    from . import benchmarks

    specs = benchmarks.run_specs(systems, envs, planners, modes, runs=n_plans, seed=seed,
                                 sst_time=float(sst_time), validate=n_rollouts,
                                 fine_steps=fine_steps)
    if workers == 1:
        records = []
        for i, spec in enumerate(specs):
            records.append(benchmarks.run(spec))
            if callback is not None:
                callback(i + 1, len(specs))
    else:
        progress = None if callback is None else (lambda done, total, _: callback(done, total))
        records = benchmarks.sweep(specs, workers=workers, progress=progress)
    rows = [dataclasses.asdict(r) for r in records]
    settings = {"envs": list(envs), "systems": list(systems), "modes": list(modes),
                "planners": list(planners), "n_plans": n_plans, "n_rollouts": n_rollouts,
                "sst_time": sst_time, "fine_steps": fine_steps, "seed": seed}
    return PaperTables(rows, settings)
