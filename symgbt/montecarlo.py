"""Monte-Carlo simulation of the true closed loop, and what it says about a plan.

The protocol of design.md §5. Each rollout draws the true initial state from the start
belief and simulates the true closed loop the plan's belief model assumed: the model gives
it (:meth:`symgbt.models.BeliefModel.closed_loop`: the system's SDE over fine steps
``h = Δt / M``, its sensor at every ``t_k``, the robot's filter and the model's controller,
for example ``u(t) = ǔ_k − K (x̂(t) − x̌(t))`` on the continuously predicted estimate for
``"ct"``, ``u_k = ǔ_k − K_d (x̂_k − x̌_k)`` computed at ``t_k`` and held for ``"dt"``; exact in
error coordinates for LTI systems, stochastic Heun with the robot's EKF for nonlinear
ones, :mod:`symgbt.models`), and this module only runs it and counts. The report's
:attr:`MonteCarloReport.predicted_cov` beside its empirical :attr:`MonteCarloReport.cov`
shows where the model's belief stops holding. Whether a rollout did what was asked is the
task's to say (:meth:`symgbt.tasks.Task.satisfied`; for "reach the goal", its final state in
the goal).

At every fine step the simulator records collisions (inside an obstacle, outside the
workspace or the velocity bounds) and controls outside ``U`` (at a measurement time both the
control before and after the update). Rollouts are vectorised and processed in chunks, so
memory stays bounded whatever their number. Randomness is drawn per block of
:data:`SEED_BLOCK` rollouts, each block with its own stream spawned from the seed, so the
same seed gives the same rollouts whatever the chunk size.
"""

from __future__ import annotations

import math
import numbers

import numpy as np
from scipy.stats import beta as beta_dist

from . import models
from ._tally import _BlockStreams, _Tally
from ._validation import as_count, as_seed, check_names
from .errors import ArgumentError, ArgumentTypeError
from .execution import REASONS, Replanning, execute
from .plan import Plan

__all__ = ["evaluate", "MonteCarloReport", "clopper_pearson_upper", "SEED_BLOCK", "runs",
           "RunsReport"]

#: Rollouts that share one random stream (a chunk holds whole blocks).
SEED_BLOCK = 1000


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
        Fraction that did what the task asks (the final state in the goal for the default
        task, the whole formula for a temporal task: :attr:`task_satisfaction_probability`).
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
    predicted_cov : ndarray
        The plan's predicted total covariance ``Γ = Σ + Λ`` at ``grid_times``.
    samples : ndarray, shape (n_samples, K M + 1, d)
        Positions of the first rollouts, for plotting.
    schedule : str
        Whose schedule the robot's filter measured by: ``"plan"`` or ``"true"``.
    task_violation_probability : ndarray or None, shape (K M + 1,)
        With a temporal task: at each fine time, the share of rollouts outside (or inside)
        a region the plan's satisfaction needs then (:meth:`TemporalTask.requirements`).
    instant_violation_probability : ndarray or None, shape (K M + 1,)
        The share that breaks the world's constraints, the control set or a needed atom at
        that time: what the plan's per-instant guarantee bounds by ``P_safe``.
    witnesses : list of (str, float) or None
        The plan's ``F``/``U`` witnesses and their times.
    """

    _FIELDS = frozenset({
        "n_rollouts", "seed", "fine_steps", "mode", "p_safe", "confidence",
        "success_probability", "collision_free_probability", "goal_probability",
        "control_ok_probability", "times", "violation_probability", "violation_by_kind",
        "max_violation_probability", "max_violation_time", "max_violation_upper",
        "chance_constraint_satisfied", "grid_times", "mean", "cov", "Sigma_hat",
        "Lambda_hat", "samples", "schedule", "_state_counts", "_control_counts",
        "predicted_cov", "position", "task_violation_probability",
        "instant_violation_probability", "witnesses"})

    def __init__(self, **fields):
        check_names("MonteCarloReport got unknown fields", fields, self._FIELDS)
        self.__dict__.update(fields)

    @property
    def task_satisfaction_probability(self):
        """The fraction of rollouts that did what the task asks (the whole formula of a
        temporal task on the fine grid; the goal reached for the default task): what the
        per-instant guarantee does not bound."""
        return self.goal_probability

    def covariance_error(self, components=None):
        """Relative error of the empirical covariance against the predicted one along the
        plan: ``‖Ĉ(t) − Γ(t)‖_F / ‖Γ(t)‖_F`` on the chosen state components.

        Parameters
        ----------
        components : sequence of int, optional
            State indices; the positions by default.

        Returns
        -------
        ndarray, shape (len(grid_times),)
        """
        idx = list(self.position if components is None else components)
        C = self.cov[:, idx][:, :, idx]
        G = self.predicted_cov[:, idx][:, :, idx]
        return np.linalg.norm(C - G, axis=(1, 2)) / np.linalg.norm(G, axis=(1, 2))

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
            "mode": self.mode, "p_safe": self.p_safe, "schedule": self.schedule,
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
        """Draw ``p̂(t)`` by kind and in total against ``P_safe`` (:func:`plotting.plot_violations`).

        Parameters
        ----------
        ax : matplotlib Axes, optional
            Where to draw; a new figure when None.

        Returns
        -------
        list of matplotlib artists
        """
        from .plotting import plot_violations

        return plot_violations(self, ax=ax)

    def plot_rollouts(self, problem, ax=None):
        """Draw the sampled rollouts in the workspace (:func:`plotting.plot_rollouts`).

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
        from .plotting import plot_rollouts

        return plot_rollouts(self, problem, ax=ax)

    def __repr__(self):
        return (f"MonteCarloReport({self.mode}, n={self.n_rollouts}, "
                f"success={self.success_probability:.4f}, "
                f"max_violation={self.max_violation_probability:.4f} "
                f"(upper {self.max_violation_upper:.4f}), "
                f"satisfied={self.chance_constraint_satisfied})")


def evaluate(problem, plan, n_rollouts=1000, seed=0, fine_steps=None, chunk_size=2000,
             n_samples=20, confidence=0.95, schedule="plan", progress=None, backend="auto",
             workers=1):
    """Simulate the true closed loop of ``plan`` and report what it measured.

    Parameters
    ----------
    problem : Problem
        The problem the plan solves (sets, noise, start belief).
    plan : Plan
        The plan (its belief model decides the controller).
    n_rollouts : int
        Number of rollouts (the paper's tables use 5000).
    seed : int, numpy.random.SeedSequence or numpy.random.Generator
        Randomness of the rollouts. Rollout ``i`` draws from the stream of block
        ``i // SEED_BLOCK`` spawned from it, so the same seed gives the same rollouts, hence
        the same counts and probabilities, whatever ``chunk_size``; the empirical moments
        agree to rounding (they are sums taken chunk by chunk).
    fine_steps : int, optional
        Fine steps ``M`` per measurement interval, a multiple of the plan's sub-steps ``m``;
        ``4 m`` by default (the protocol asks for ``M >= 4m``).
    chunk_size : int
        Rollouts simulated at once (bounds the memory); rounded up to whole seed blocks.
    n_samples : int
        Rollouts whose positions are kept for plotting.
    confidence : float
        Level of the Clopper–Pearson bounds.
    schedule : {"plan", "true"}
        With sensing regions (:class:`symgbt.Sensing`): the robot's filter measures when the
        plan's schedule says so (``"plan"``, decided by the nominal, what the belief
        assumed), or where its true position at ``t_k`` is (``"true"``, each rollout its own
        schedule and Kalman gains), to show how far the nominal rule is from it.
    progress : callable, optional
        ``progress(done, n_rollouts)`` after each chunk.
    backend : {"auto", "numpy"}
        ``"auto"``: LTI plans with the plan's schedule run their fine steps in the compiled
        rollout loop (:mod:`symgbt.kernels.rollout`) when a C compiler is found;
        ``"numpy"``: the numpy loop everywhere (the reference: the same draws, the same
        counts; the moments agree to rounding).
    workers : int
        Threads that simulate a chunk's seed blocks at once in the compiled loop (each block
        draws from its own stream, so the counts are the same whatever the number; at most
        the blocks of a chunk, ``chunk_size / SEED_BLOCK``). The numpy loop runs in one.

    Returns
    -------
    MonteCarloReport
    """
    Plan.judged_on(plan, problem, "the rollouts are checked against this problem")
    n_rollouts = _positive_int("n_rollouts", n_rollouts)
    chunk_size = _positive_int("chunk_size", chunk_size)
    workers = _positive_int("workers", workers)
    fine_steps = plan.fine_steps(fine_steps)
    as_count("n_samples", n_samples)
    _check_confidence_progress(confidence, progress)
    if schedule not in ("plan", "true"):
        raise ArgumentError(f"schedule must be 'plan' or 'true'; got {schedule!r}.", "schedule")
    if schedule == "true" and problem.sensing is None:
        raise ArgumentError("schedule must be 'plan' for a problem without sensing regions "
                            "(every t_k is measured); got 'true'.", "schedule")
    if backend not in ("auto", "numpy"):
        raise ArgumentError(f"backend must be 'auto' or 'numpy'; got {backend!r}.", "backend")
    seed = as_seed("seed", seed)
    blocks = -(-n_rollouts // SEED_BLOCK)
    if isinstance(seed, np.random.Generator):
        streams = seed.spawn(blocks)
    else:
        ss = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
        streams = [np.random.default_rng(c) for c in ss.spawn(blocks)]
    per_chunk = max(1, -(-chunk_size // SEED_BLOCK))
    model, _ = models.plan_model(problem, plan)
    if schedule == "true":
        model.require("true_schedule", "schedule", "schedule='true'")
    loop = model.closed_loop(plan, fine_steps, true_schedule=schedule == "true")
    loop.backend, loop.workers = backend, workers
    tally = _Tally(problem, loop, n_samples, model)
    done = 0
    for b0 in range(0, blocks, per_chunk):
        chunk = streams[b0:b0 + per_chunk]
        sizes = [min(SEED_BLOCK, n_rollouts - (b0 + i) * SEED_BLOCK) for i in range(len(chunk))]
        c = sum(sizes)
        loop.run(_BlockStreams(chunk, sizes), tally)
        done += c
        if progress is not None:
            progress(done, n_rollouts)
    return _report(tally, n_rollouts, seed if isinstance(seed, numbers.Integral) else None,
                   confidence)



def _report(tally, N, seed, confidence):
    """The report of ``N`` rollouts from what ``tally`` counted."""
    acc, loop = tally.acc, tally.loop
    fine = loop.fine_steps
    times = np.arange(loop.steps + 1) * loop.step
    # measurement times exactly
    times[::fine] = np.arange(loop.n_intervals + 1) * loop.dt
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
    mean = mean + loop.moment_offset
    _, Se = cov("se", "see")
    _, Sd = cov("sd", "sdd")
    plan = loop.plan
    return MonteCarloReport(
        n_rollouts=N, seed=seed, fine_steps=fine, mode=plan.mode,
        p_safe=tally.problem.p_safe, confidence=confidence,
        success_probability=acc["success"] / N,
        collision_free_probability=acc["free"] / N,
        goal_probability=acc["goal"] / N,
        control_ok_probability=acc["ctrl_ok"] / N,
        times=times, violation_probability=p,
        violation_by_kind={k: acc[k] / N for k in tally.kinds},
        max_violation_probability=float(p[i]), max_violation_time=float(times[i]),
        max_violation_upper=upper,
        chance_constraint_satisfied=bool(p[i] <= tally.problem.p_safe),
        grid_times=times[loop.grid], mean=mean, cov=C, Sigma_hat=Se, Lambda_hat=Sd,
        samples=acc["samples"][: acc["kept"]], schedule=loop.schedule,
        predicted_cov=plan.belief.total_cov, position=tuple(tally.position),
        _state_counts=acc["state"], _control_counts=acc["control"],
        task_violation_probability=acc["task"] / N if "task" in acc else None,
        instant_violation_probability=acc["with_task"] / N if "task" in acc else None,
        witnesses=tally.witnesses,
    )


def _check_confidence_progress(confidence, progress):
    if isinstance(confidence, bool) or not isinstance(confidence, numbers.Real) \
            or not 0 < confidence < 1:
        raise ArgumentError(f"confidence must lie in (0, 1); got {confidence!r}.",
                            "confidence")
    if progress is not None and not callable(progress):
        raise ArgumentTypeError(f"progress must be callable; got {type(progress).__name__}.",
                                "progress")


def _positive_int(name, v):
    if not isinstance(v, numbers.Integral) or isinstance(v, bool) or v < 1:
        raise ArgumentError(f"{name} must be a positive integer; got {v!r}.", name)
    return int(v)


class RunsReport:
    """What many executions of one plan measured (:func:`runs`): whole-run outcomes, with
    and without replanning, and every replan.

    Parameters
    ----------
    outcomes : list of dict
        Per run (as :attr:`outcomes`).
    samples : list of Run
        Runs kept whole.
    seed : int or None
        The seed.
    replan : bool
        Whether the runs replanned.
    confidence : float
        Level of the Clopper–Pearson bound.

    Attributes
    ----------
    n_runs : int
        Executions.
    seed : int or None
        The seed they were spawned from.
    replan : bool
        Whether they replanned.
    success_probability : float
        Fraction that reached the goal with no collision and no control outside ``U``.
    goal_probability : float
        Fraction whose true path satisfied the task.
    collision_free_probability : float
        Fraction with no state violation.
    control_ok_probability : float
        Fraction with every control in ``U``.
    revealed_collision_probability : float
        Fraction whose true position entered a revealed obstacle.
    success_lower : float
        One-sided Clopper–Pearson lower bound of the success probability.
    replans_per_run : float
        Mean replanning attempts per run.
    latencies : ndarray
        Seconds from trigger to new plan of every replan.
    reasons : dict
        Replans by reason (:data:`symgbt.execution.REASONS`).
    adopted : int
        Replans whose plan was flown.
    outcomes : list of dict
        Per run: ``success``, ``reached_goal``, ``collided``, ``collided_revealed``,
        ``control_violated``, ``duration``, ``replans`` (each a :meth:`Replan.to_dict`).
    samples : list of Run
        The first runs, whole (``keep``).
    """

    def __init__(self, outcomes, samples, seed, replan, confidence):
        N = len(outcomes)
        self.n_runs, self.seed, self.replan, self.confidence = N, seed, replan, confidence
        self.outcomes, self.samples = outcomes, samples

        def share(key, value=True):
            return sum(o[key] == value for o in outcomes) / N

        self.success_probability = share("success")
        self.goal_probability = share("reached_goal")
        self.collision_free_probability = share("collided", False)
        self.control_ok_probability = share("control_violated", False)
        self.revealed_collision_probability = share("collided_revealed")
        fails = sum(not o["success"] for o in outcomes)
        self.success_lower = float(1.0 - clopper_pearson_upper(fails, N, confidence))
        reps = [r for o in outcomes for r in o["replans"]]
        self.replans_per_run = len(reps) / N
        self.latencies = np.array([r["seconds"] for r in reps])
        self.reasons = {k: sum(r["reason"] == k for r in reps) for k in REASONS}
        self.adopted = sum(bool(r["adopted"]) for r in reps)

    def latency(self, q=50):
        """A percentile of the replanning latencies, seconds (nan without replans).

        Parameters
        ----------
        q : float
            The percentile, in [0, 100].

        Returns
        -------
        float
        """
        return float(np.percentile(self.latencies, q)) if self.latencies.size else math.nan

    def to_dict(self):
        """Plain-data summary."""
        return {"n_runs": self.n_runs, "seed": self.seed, "replan": self.replan,
                "success_probability": self.success_probability,
                "success_lower": self.success_lower,
                "goal_probability": self.goal_probability,
                "collision_free_probability": self.collision_free_probability,
                "control_ok_probability": self.control_ok_probability,
                "revealed_collision_probability": self.revealed_collision_probability,
                "replans_per_run": self.replans_per_run, "reasons": self.reasons,
                "adopted": self.adopted, "latency_median": self.latency(50),
                "latency_p99": self.latency(99)}

    def __repr__(self):
        return (f"RunsReport(n={self.n_runs}, replan={self.replan}, "
                f"success={self.success_probability:.4f} (lower {self.success_lower:.4f}), "
                f"replans/run={self.replans_per_run:.3g})")


def runs(problem, plan, n_runs=100, seed=0, replan=False, reveal=(), fine_steps=None,
         gate=0.9999, confidence=0.95, keep=0, executor=None, chunk_size=10, progress=None):
    """Execute ``plan`` on the true system ``n_runs`` times (:func:`symgbt.execute`), with
    or without replanning, and report the whole-run outcomes.

    Parameters
    ----------
    problem : Problem
        The problem the plan solves.
    plan : Plan
        The plan.
    n_runs : int
        Executions.
    seed : int or numpy.random.SeedSequence
        Run ``i`` draws from child ``i`` spawned from it, so the outcomes do not depend on
        ``executor`` or ``chunk_size``.
    replan : bool or Replanning
        Whether and how each run replans.
    reveal : sequence of (float, Polytope)
        Obstacles revealed during every run, and when.
    fine_steps : int, optional
        Fine steps per interval (``4 m``).
    gate : float or None
        The executors' chi-square gate.
    confidence : float
        Level of the Clopper–Pearson bound.
    keep : int
        Runs kept whole (:attr:`RunsReport.samples`).
    executor : concurrent.futures.Executor, optional
        Where to run chunks of runs (a process pool, or a Dask cluster's
        ``client.get_executor()``); in this process by default.
    chunk_size : int
        Runs per task submitted to ``executor``.
    progress : callable, optional
        ``progress(done, n_runs)`` after each chunk.

    Returns
    -------
    RunsReport
    """
    keep, replanning = as_count("keep", keep), Replanning.of(replan)
    Plan.judged_on(plan, problem, "the runs fly it in this problem")
    n_runs, chunk_size = _positive_int("n_runs", n_runs), _positive_int("chunk_size", chunk_size)
    _check_confidence_progress(confidence, progress)
    seed = as_seed("seed", seed)
    if isinstance(seed, np.random.Generator):
        raise ArgumentTypeError("seed must be an int or a numpy.random.SeedSequence (each run "
                                "spawns its own stream); got a Generator.", "seed")
    ss = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
    children = ss.spawn(n_runs)
    chunks = [list(range(i, min(i + chunk_size, n_runs))) for i in range(0, n_runs, chunk_size)]
    args = (problem, plan, replanning, reveal, fine_steps, gate, keep)
    outcomes, samples, done = [None] * n_runs, [], 0
    if executor is None:
        results = (_run_chunk(c, [children[i] for i in c], *args) for c in chunks)
    else:
        futures = [executor.submit(_run_chunk, c, [children[i] for i in c], *args)
                   for c in chunks]
        results = (f.result() for f in futures)
    for c, (outs, kept) in zip(chunks, results):
        for i, o in zip(c, outs):
            outcomes[i] = o
        samples += kept
        done += len(c)
        if progress is not None:
            progress(done, n_runs)
    samples.sort(key=lambda r: r[0])
    return RunsReport(outcomes, [r for _, r in samples], seed if isinstance(seed, numbers.Integral)
                      else None, replanning is not None, confidence)


def _run_chunk(indices, seeds, problem, plan, replanning, reveal, fine_steps, gate, keep):
    """Runs of one chunk: their outcomes, and the whole runs among the first ``keep``."""
    outs, kept = [], []
    for i, ss in zip(indices, seeds):
        run = execute(problem, plan, seed=np.random.default_rng(ss), replan=replanning,
                      reveal=reveal, fine_steps=fine_steps, gate=gate)
        outs.append({"success": run.success, "reached_goal": run.reached_goal,
                     "collided": run.collided, "collided_revealed": run.collided_revealed,
                     "control_violated": run.control_violated,
                     "duration": float(run.times[-1]),
                     "replans": [r.to_dict() for r in run.replans]})
        if i < keep:
            kept.append((i, run))
    return outs, kept
