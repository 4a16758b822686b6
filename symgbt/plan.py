"""Plans and planning results, with saving and loading that never pickles.

A :class:`Plan` is what a controller executes: one nominal control per measurement interval
from ``t0 = 0``, the feedback gain, the name of the belief model it was checked with
(:mod:`symgbt.models`), and the expected belief along it. A :class:`PlanResult` adds the
status of the search, the cost and the statistics. Both save to JSON (floats written with
``repr``, so a round trip is exact).
"""

from __future__ import annotations

import enum
import hashlib
import json
import numbers
import warnings
from pathlib import Path

import numpy as np

from . import models
from ._docs import shared
from ._validation import as_array, as_positive
from .belief import BeliefTrajectory
from .errors import ArgumentError, ArgumentTypeError, DimensionError, ResultFileError, SymgbtError
from .io import problem_from_dict, problem_to_dict
from .sensing import Schedule
from .settings import CheckSettings
from .systems import check_system, system_from_dict

__all__ = ["Plan", "PlanResult", "PlanStatus", "problem_digest"]

_FORMAT = "symgbt-plan-result/1"
_KEYS = ("status", "cost", "stats", "seed", "planner", "mode", "params", "plan", "problem")


class PlanStatus(enum.Enum):
    """How a search ended (in the manner of OMPL's ``PlannerStatus``)."""

    #: A plan from the start to the goal that keeps every chance constraint.
    SOLVED = "solved"
    #: The budget ran out before the goal was reached; the plan goes to the node closest to it.
    APPROXIMATE = "approximate"
    #: The budget ran out and no edge left the start: there is no plan.
    TIMEOUT = "timeout"
    #: The start belief violates a constraint of the mode's checker.
    INVALID_START = "invalid start"
    #: The goal cannot be reached by any belief (too small, outside, inside an obstacle).
    INVALID_GOAL = "invalid goal"
    #: A complete planner proved that no plan exists (the deterministic baseline's program).
    INFEASIBLE = "infeasible"


class Plan:
    """A nominal plan and the expected belief along it.

    Parameters
    ----------
    mode : str
        The name of the belief model the plan was checked with (:data:`symgbt.models.MODES`).
    system : LinearSystem or NonlinearSystem
        The system.
    gain : array_like, shape (m, n)
        Feedback gain of the controller the plan assumes (continuous LQR for ``"ct"``,
        discrete LQR, updated at measurements and held, for ``"dt"``).
    controls : array_like, shape (k, m)
        One nominal control per measurement interval, from ``t0 = 0``.
    belief : BeliefTrajectory
        CT: the dense grid, ``k m + 1`` points; DT: the measurement times, ``k + 1`` points.
    substeps : int
        Grid sub-steps ``m`` of the CT belief.
    problem_digest : dict, optional
        Short digests of the parts of the problem the plan was made for (see
        :func:`problem_digest`); :func:`symgbt.montecarlo.evaluate` compares them.
    schedule : Schedule, optional
        The measurement at each of ``t_1 .. t_k`` (its ``R``, or none) when the problem has
        sensing regions; None: the system's ``R`` at every one.
    gains : array_like, shape (k, m, n), optional
        The feedback gain of each interval, when the planner chose one per edge
        (``CheckSettings(gains=...)``); None: ``gain`` for every interval.
    settings : CheckSettings, optional
        How the plan was checked (its model's settings; ``substeps`` must agree); None for a
        plan that does not say (then the problem's serve, with ``substeps``).

    Attributes
    ----------
    measured : ndarray of bool, shape (k,)
        Whether the plan's belief has a measurement at each of ``t_1 .. t_k``.
    measurement_noise : ndarray, shape (k, p, p)
        The ``R`` of each (zeros where nothing is measured).
    gains : ndarray, shape (k, m, n)
        The feedback gain of each interval (``gain`` repeated for a fixed gain).
    witnesses : list of (str, (float, float), float)
        With a temporal task (:class:`symgbt.TemporalTask`): for every ``F`` and ``U`` the
        plan's satisfaction rests on, its operand, its window in seconds from ``t0`` and the
        instant ``t*`` at which the plan claims the operand with at least its allocated
        probability; empty otherwise.

    Raises
    ------
    DimensionError
        When the belief's grid does not match the controls (its number of points or its
        last time).
    """

    def __init__(self, mode, system, gain, controls, belief, substeps=10, problem_digest=None,
                 schedule=None, gains=None, settings=None):
        check_system(system)
        self._model = models.model_class(mode, system)
        self.mode = mode
        self.system = system
        self.gain = as_array("gain", gain, shape=(system.n_controls, system.n_states))
        self.controls = as_array("controls", controls, shape=(None, system.n_controls))
        if not isinstance(belief, BeliefTrajectory):
            raise ArgumentTypeError(
                f"belief must be a BeliefTrajectory; got {type(belief).__name__}.", "belief")
        self.belief = belief
        self.substeps = as_positive("substeps", substeps, integer=True)
        k = self.controls.shape[0]
        want = self._model.grid_points(k, self.substeps)
        if len(belief) != want:
            raise DimensionError(
                f"belief must hold {want} grid points for {k} intervals of a {mode!r} plan "
                f"with {self.substeps} sub-steps; got {len(belief)}.", "belief")
        end = belief.t0 + k * system.dt
        if abs(belief.times[-1] - end) > 1e-9 * max(1.0, abs(end)):
            raise DimensionError(f"belief must end at t = {end:g} ({k} intervals of "
                                 f"{system.dt:g}); got {belief.times[-1]:g}.", "belief")
        self.problem_digest = None if problem_digest is None else dict(problem_digest)
        if schedule is not None:
            if not isinstance(schedule, Schedule):
                raise ArgumentTypeError(f"schedule must be a Schedule or None; got "
                                        f"{type(schedule).__name__}.", "schedule")
            if len(schedule) != k:
                raise DimensionError(f"schedule must hold {k} measurements (one per "
                                     f"interval); got {len(schedule)}.", "schedule")
        self.schedule = schedule
        self._gains = None if gains is None else as_array(
            "gains", gains, shape=(k, system.n_controls, system.n_states))
        if settings is not None:
            if not isinstance(settings, CheckSettings):
                raise ArgumentTypeError(f"settings must be a CheckSettings or None; got "
                                        f"{type(settings).__name__}.", "settings")
            if settings.substeps != self.substeps:
                raise ArgumentError(f"settings must have the plan's substeps "
                                    f"({self.substeps}); got {settings.substeps}.", "settings")
        self._settings = settings
        self.witnesses = []

    @property
    def settings(self):
        """How the plan was checked (:class:`~symgbt.CheckSettings`; the defaults with its
        ``substeps`` when it does not say)."""
        if self._settings is None:
            return CheckSettings(substeps=self.substeps)
        return self._settings

    @shared
    def settings_for(self, problem):
        """The settings to judge the plan by on ``problem``: its own when it has them, else
        the problem's with the plan's ``substeps``.

        {problem}

        Returns
        -------
        CheckSettings
        """
        if self._settings is not None:
            return self._settings
        return problem.settings.replace(substeps=self.substeps, gains=None)

    @property
    def gains(self):
        """The feedback gain of each interval, shape (k, m, n)."""
        if self._gains is None:
            return np.repeat(self.gain[None], self.n_intervals, axis=0)
        return self._gains

    def gain_choices(self):
        """The distinct gains of the plan and which one each interval uses.

        Returns
        -------
        gains : ndarray, shape (G, m, n)
        index : ndarray of int, shape (k,)
        """
        if self._gains is None:
            return self.gain[None], np.zeros(self.n_intervals, dtype=np.int64)
        if self.n_intervals == 0:
            return self.gain[None], np.zeros(0, dtype=np.int64)
        G, index = np.unique(self._gains, axis=0, return_inverse=True)
        return G, index.reshape(-1)

    @property
    def measured(self):
        """Whether each of ``t_1 .. t_k`` has a measurement (bool array, shape (k,))."""
        if self.schedule is None:
            return np.ones(self.n_intervals, dtype=bool)
        return self.schedule.measured

    @property
    def measurement_noise(self):
        """The ``R`` at each of ``t_1 .. t_k``, shape (k, p, p), zeros where none."""
        p = self.system.n_outputs
        if self.schedule is None:
            return np.repeat(self.system.R[None], self.n_intervals, axis=0)
        return self.schedule.matrices(p)

    def fine_steps(self, fine_steps=None):
        """The fine steps ``M`` per interval of a simulation of the plan (Monte Carlo, an
        execution): ``4 m`` by default, else a multiple of its sub-steps ``m``.

        Parameters
        ----------
        fine_steps : int, optional
            The steps asked for.

        Returns
        -------
        int
        """
        if fine_steps is None:
            return 4 * self.substeps
        if isinstance(fine_steps, bool) or not isinstance(fine_steps, numbers.Integral) \
                or fine_steps < 1:
            raise ArgumentError(f"fine_steps must be a positive integer; got {fine_steps!r}.",
                                "fine_steps")
        if fine_steps % self.substeps:
            raise ArgumentError(f"fine_steps must be a multiple of the plan's substeps m = "
                                f"{self.substeps}; got {fine_steps}.", "fine_steps")
        return int(fine_steps)

    @classmethod
    def from_model(cls, model, controls, gains=None):
        """The plan of ``controls`` under a belief model, from its problem's start.

        Parameters
        ----------
        model : BeliefModel
            The model (:func:`symgbt.models.model`).
        controls : array_like, shape (k, m)
            Nominal controls.
        gains : array_like of int, shape (k,), optional
            The index of each interval's gain in ``model.gains`` (0 by default).

        Returns
        -------
        Plan
        """
        m = model.system.n_controls
        controls = np.zeros((0, m)) if np.size(controls) == 0 else \
            as_array("controls", controls, shape=(None, m))
        traj = model.trajectory(controls, gains)
        per = model.plan_gains(traj, gains)
        gain = per[0] if per is not None and len(per) else model.gain
        plan = cls(model.mode, model.system, gain, controls, traj, model.substeps,
                   problem_digest(model.problem), model.schedule(controls), per,
                   model.settings if model.can("designs_gains")   # the designs' weights
                   else model.settings.replace(gains=None))       # the gains are the plan's
        task = model.problem.task
        if task.dense and len(controls):
            plan.witnesses = task.requirements(model, plan)[1]
        return plan

    @classmethod
    def from_controls(cls, problem, controls, mode="ct", gain=None):
        """The plan of ``controls`` on ``problem``, its belief propagated by the model.

        Parameters
        ----------
        problem : Problem
            The problem (start belief, system, sub-steps).
        controls : array_like, shape (k, m)
            Nominal controls, one per measurement interval.
        mode : str
            The belief model (:data:`symgbt.models.MODES`).
        gain : array_like, shape (m, n), optional
            Feedback gain; the model's default.

        Returns
        -------
        Plan
        """
        return cls.from_model(models.model(problem, mode, gain=gain), controls)

    @property
    def n_intervals(self):
        """Number ``k`` of measurement intervals."""
        return self.controls.shape[0]

    @property
    def duration(self):
        """``k Δt``."""
        return self.n_intervals * self.system.dt

    @property
    def times(self):
        """Times of the belief grid."""
        return self.belief.times

    def length(self):
        """Length of the nominal mean path in the workspace (on the dense grid).

        Returns
        -------
        float
        """
        P = self._model.dense_means(self)[:, list(self.system.position)]
        return float(np.sum(np.linalg.norm(np.diff(P, axis=0), axis=1)))

    def to_dict(self):
        """Plain-data form for saving."""
        b = self.belief
        return {
            "mode": self.mode,
            "system": self.system.to_dict(),
            "gain": self.gain.tolist(),
            "controls": self.controls.tolist(),
            "substeps": self.substeps,
            "belief": {
                "times": b.times.tolist(),
                "means": b.means.tolist(),
                "Sigma": b.Sigma.tolist(),
                "Lambda": b.Lambda.tolist(),
                "t0": b.t0,
            },
            "problem_digest": self.problem_digest,
            "schedule": None if self.schedule is None else [
                None if R is None else np.asarray(R).tolist() for R in self.schedule.noises],
            "gains": None if self._gains is None else self._gains.tolist(),
            "settings": None if self._settings is None else self._settings.to_dict(),
            "witnesses": [[w, list(window), t] for w, window, t in self.witnesses],
        }

    @classmethod
    @shared
    def from_dict(cls, data):
        """Inverse of :meth:`to_dict`.

        {from_dict}

        Returns
        -------
        Plan
        """
        system = system_from_dict(data["system"])
        gain = np.array(data["gain"], dtype=float)
        cls_ = models.model_class(data["mode"], system)
        b = data["belief"]
        controls = np.array(data["controls"], dtype=float).reshape(-1, system.n_controls)
        gains = data.get("gains")
        if gains is None:
            dynamics = cls_.belief_dynamics(system, gain)
        else:
            gains = np.array(gains, dtype=float).reshape(-1, *gain.shape)
            made = {}
            dynamics = [made.setdefault(K.tobytes(), cls_.belief_dynamics(system, K))
                        for K in gains]
        traj = BeliefTrajectory(b["times"], b["means"], b["Sigma"], b["Lambda"],
                                controls=controls, dynamics=dynamics, t0=b["t0"])
        sched = data.get("schedule")
        if sched is not None:
            sched = Schedule([None if R is None else np.array(R, dtype=float) for R in sched])
        settings = data.get("settings")
        settings = None if settings is None else CheckSettings.from_dict(settings)
        plan = cls(data["mode"], system, gain, controls, traj, data.get("substeps", 10),
                   data.get("problem_digest"), sched, gains, settings)
        plan.witnesses = [(w, tuple(window), t) for w, window, t in data.get("witnesses", [])]
        return plan

    def differences(self, problem):
        """The parts of ``problem`` that differ from the problem the plan was made for.

        Parameters
        ----------
        problem : Problem
            A problem.

        Returns
        -------
        list of str
            Keys of :func:`symgbt.io.problem_to_dict` (``"start"``, ``"obstacles"``, ...);
            empty when they agree or when the plan carries no digest.
        """
        if self.problem_digest is None:
            return []
        now = problem_digest(problem)
        return [k for k in now if self.problem_digest.get(k) != now[k]]

    @staticmethod
    def judged_on(plan, problem, purpose):
        """Check the arguments of a judgement of ``plan`` on ``problem`` (a certificate, a
        Monte Carlo): their types, then :meth:`check_problem`.

        Parameters
        ----------
        plan : Plan
            The plan.
        problem : Problem
            The problem.
        purpose : str
            The end of a warning (see :meth:`check_problem`).

        Raises
        ------
        ArgumentTypeError
            When either is of the wrong type.
        """
        from .problem import Problem

        if not isinstance(problem, Problem):
            raise ArgumentTypeError(f"problem must be a Problem; got {type(problem).__name__}.",
                                    "problem")
        if not isinstance(plan, Plan):
            raise ArgumentTypeError(f"plan must be a Plan; got {type(plan).__name__}.", "plan")
        plan.check_problem(problem, purpose)

    def check_problem(self, problem, purpose):
        """Refuse a problem the plan cannot be judged on; warn about one it was not made for.

        An error where a judgement would be wrong (another system, another start), a
        warning naming what else differs (:meth:`differences`; the settings of the
        planner's check, ``check``, ``barrier_rate`` and ``substeps``, change what a planner
        accepts, not a judgement of the plan, and are not named).

        Parameters
        ----------
        problem : Problem
            The problem to judge the plan on.
        purpose : str
            The end of the warning (``"the rollouts are checked against this problem"``).

        Raises
        ------
        ArgumentError
            When the plan is of another system or starts from another belief.
        """
        if self.system != problem.system:
            raise ArgumentError("plan must be a plan for problem.system; got a plan of "
                                "another system.", "plan")
        b0, s = self.belief[0], problem.start
        for name, a, b in (("mean", b0.mean, s.mean), ("Sigma", b0.Sigma, s.Sigma),
                           ("Lambda", b0.Lambda, s.Lambda)):
            if not np.allclose(a, b, rtol=1e-9, atol=1e-12):
                fmt = lambda v: np.array2string(np.asarray(v).ravel(), precision=4)  # noqa
                raise ArgumentError(f"plan must start from problem.start; its belief starts "
                                    f"with another {name} ({fmt(a)} against {fmt(b)}).", "plan")
        # the planner's check settings change what the planner accepts, not the judgement
        diff = [k for k in self.differences(problem)
                if k not in ("start", "system", "check", "barrier_rate", "substeps")]
        if diff:
            warnings.warn(f"the plan was made for a problem whose {', '.join(diff)} differ "
                          f"from this one's; {purpose}.", UserWarning, stacklevel=3)

    def __repr__(self):
        return (f"Plan(mode={self.mode!r}, intervals={self.n_intervals}, "
                f"duration={self.duration:g})")


class PlanResult:
    """The outcome of a search.

    Parameters
    ----------
    status : PlanStatus
        How the search ended.
    plan : Plan or None
        The plan (to the goal when solved; to the node closest to it when approximate).
    cost : float
        Cost of the plan (``inf`` without one).
    stats : dict
        Iterations, nodes, time to the first solution, edges rejected by each constraint
        kind, cost history and the like.
    seed : int or None
        The seed of the search.
    planner : str
        The planner's name (``"rrt"``, ``"sst"``).
    mode : str
        The belief model's name (``"ct"``, ``"dt"``).
    params : dict
        The planner's parameters.
    problem : Problem, optional
        The problem, saved with the result.
    message : str
        Why the search ended that way.
    """

    def __init__(self, status, plan, cost, stats, seed, planner, mode, params, problem=None,
                 message=""):
        self.status = PlanStatus(status)
        self.plan = plan
        self.cost = float(cost)
        self.stats = dict(stats)
        self.seed = seed
        self.planner = planner
        self.mode = mode
        self.params = dict(params)
        self.problem = problem
        self.message = message

    @property
    def solved(self):
        """True when the plan reaches the goal."""
        return self.status is PlanStatus.SOLVED

    def to_dict(self):
        """Plain-data form for saving."""
        return {
            "format": _FORMAT,
            "status": self.status.value,
            "cost": _num(self.cost),
            "stats": _plain(self.stats),
            "seed": self.seed,
            "planner": self.planner,
            "mode": self.mode,
            "params": _plain(self.params),
            "message": self.message,
            "plan": None if self.plan is None else self.plan.to_dict(),
            "problem": None if self.problem is None else problem_to_dict(self.problem),
        }

    @classmethod
    def from_dict(cls, data):
        """Inverse of :meth:`to_dict`.

        Parameters
        ----------
        data : dict
            A saved result, as :meth:`to_dict` wrote it (and JSON read it back).

        Returns
        -------
        PlanResult
        """
        if not isinstance(data, dict) or data.get("format") != _FORMAT:
            got = (f"format {data.get('format')!r}" if isinstance(data, dict)
                   else f"a JSON {type(data).__name__}")
            raise ResultFileError(f"data must be a saved PlanResult ({_FORMAT}); got {got}.",
                                  "data")
        missing = [k for k in _KEYS if k not in data]
        if missing:
            raise ResultFileError(f"key {missing[0]!r}: missing from the saved PlanResult.",
                                  missing[0])
        key = "status"
        try:
            status = PlanStatus(data["status"])
            key = "plan"
            plan = None if data["plan"] is None else Plan.from_dict(data["plan"])
            key = "problem"
            problem = None if data["problem"] is None else problem_from_dict(data["problem"])
            key = "cost"
            cost = float(data["cost"])
            key = "stats"
            stats = _unplain(dict(data["stats"]))
            key = "params"
            params = dict(data["params"])
        except (SymgbtError, KeyError, TypeError, ValueError, AttributeError) as exc:
            what = f"missing key {exc}" if isinstance(exc, KeyError) else str(exc)
            raise ResultFileError(f"key {key!r}: {what}", key) from None
        if plan is not None and problem is not None and plan.system != problem.system:
            raise ResultFileError("key 'plan': the plan's system is not the problem's.", "plan")
        return cls(status, plan, cost, stats, data["seed"], data["planner"], data["mode"],
                   params, problem, data.get("message", ""))

    @shared
    def save(self, path):
        """Write the result as JSON.

        Parameters
        ----------
        {write_path}
        """
        path = Path(path)
        path.write_text(json.dumps(self.to_dict(), indent=1, allow_nan=False))
        return path

    @classmethod
    def load(cls, path):
        """Read a result written by :meth:`save`.

        Parameters
        ----------
        path : str or Path
            File to read.

        Returns
        -------
        PlanResult

        Raises
        ------
        ResultFileError
            Naming the file and what is wrong with it (not JSON, not a saved result, a key
            missing or malformed).
        """
        path = Path(path)
        try:
            text = path.read_bytes().decode("utf-8")
        except UnicodeDecodeError:
            raise ResultFileError(f"{path}: not a text file (a saved PlanResult is JSON).",
                                  "path") from None
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ResultFileError(f"{path}: not valid JSON ({exc}); a saved PlanResult is "
                                  "the JSON that PlanResult.save writes.", "path") from None
        try:
            return cls.from_dict(data)
        except ResultFileError as exc:
            raise ResultFileError(f"{path}: {exc}", exc.parameter) from None

    def __repr__(self):
        return (f"PlanResult(status={self.status.value!r}, planner={self.planner!r}, "
                f"mode={self.mode!r}, cost={self.cost:.4g}, "
                f"iterations={self.stats.get('iterations')}, nodes={self.stats.get('nodes')})")


def problem_digest(problem):
    """Short digests of the parts of a problem (keys of :func:`symgbt.io.problem_to_dict`).

    Parameters
    ----------
    problem : Problem
        The problem to fingerprint.

    Returns
    -------
    dict of str to str
        A 12-hex-digit SHA-256 prefix of each part's JSON.
    """
    return {k: hashlib.sha256(json.dumps(v, sort_keys=True).encode()).hexdigest()[:12]
            for k, v in problem_to_dict(problem).items()}


def _num(x):
    x = float(x)
    return x if np.isfinite(x) else ("inf" if x > 0 else "-inf" if x < 0 else "nan")


def _unplain(obj):
    """Inverse of :func:`_plain` for the non-finite floats it wrote as strings."""
    if isinstance(obj, dict):
        return {k: _unplain(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_unplain(v) for v in obj]
    if obj in ("inf", "-inf", "nan"):
        return float(obj)
    return obj


def _plain(obj):
    """Convert numpy scalars/arrays and non-finite floats into JSON-safe plain data."""
    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _plain(obj.tolist())
    if isinstance(obj, np.bool_ | bool):
        return bool(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, float | np.floating):
        return _num(obj)
    return obj
