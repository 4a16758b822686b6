"""Plans and planning results, with saving and loading that never pickles.

A :class:`Plan` is what a controller executes: one nominal control per measurement interval
from ``t0 = 0``, the feedback gain, the mode whose belief model it was checked with, and the
expected belief along it. A :class:`PlanResult` adds the status of the search, the cost and
the statistics. Both save to JSON (floats written with ``repr``, so a round trip is exact).
"""

from __future__ import annotations

import enum
import json
from pathlib import Path

import numpy as np

from ._validation import as_array
from .belief import BeliefTrajectory, GaussianBelief
from .dynamics import BeliefDynamics, DiscreteBeliefDynamics
from .systems import LinearSystem

__all__ = ["Plan", "PlanResult", "PlanStatus"]

_FORMAT = "symgbt-plan-result/1"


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


class Plan:
    """A nominal plan and the expected belief along it.

    Parameters
    ----------
    mode : {"ct", "dt"}
        The belief model the plan was checked with.
    system : LinearSystem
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
    """

    def __init__(self, mode, system, gain, controls, belief, substeps=10):
        if mode not in ("ct", "dt"):
            raise ValueError(f"mode must be 'ct' or 'dt'; got {mode!r}.")
        if not isinstance(system, LinearSystem):
            raise TypeError(f"system must be a LinearSystem; got {type(system).__name__}.")
        self.mode = mode
        self.system = system
        self.gain = as_array("gain", gain, shape=(system.n_controls, system.n_states))
        self.controls = as_array("controls", controls, shape=(None, system.n_controls))
        if not isinstance(belief, BeliefTrajectory):
            raise TypeError(f"belief must be a BeliefTrajectory; got {type(belief).__name__}.")
        self.belief = belief
        self.substeps = int(substeps)

    @classmethod
    def from_controls(cls, mode, system, gain, start, controls, substeps=10):
        """Build a plan by propagating ``start`` under ``controls`` with the mode's model.

        Parameters
        ----------
        mode : {"ct", "dt"}
            Belief model.
        system : LinearSystem
            The system.
        gain : array_like, shape (m, n)
            Feedback gain.
        start : GaussianBelief
            Belief at ``t0 = 0``.
        controls : array_like, shape (k, m)
            Nominal controls.
        substeps : int
            Grid sub-steps for the CT belief.

        Returns
        -------
        Plan
        """
        controls = np.asarray(controls, dtype=float).reshape(-1, system.n_controls)
        if len(controls) == 0:  # the start already meets the goal test
            model = (BeliefDynamics if mode == "ct" else DiscreteBeliefDynamics)(system, gain)
            traj = BeliefTrajectory([0.0], start.mean[None], start.Sigma[None],
                                    start.Lambda[None], controls=controls, dynamics=model)
        elif mode == "ct":
            traj = BeliefDynamics(system, gain).propagate(start, controls, substeps=substeps)
        elif mode == "dt":
            traj = DiscreteBeliefDynamics(system, gain).propagate(start, controls)
        else:
            raise ValueError(f"mode must be 'ct' or 'dt'; got {mode!r}.")
        return cls(mode, system, gain, controls, traj, substeps)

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
        P = _dense_positions(self)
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
        Plan
        """
        system = LinearSystem.from_dict(data["system"])
        gain = np.array(data["gain"], dtype=float)
        model = (BeliefDynamics if data["mode"] == "ct" else DiscreteBeliefDynamics)(system, gain)
        b = data["belief"]
        controls = np.array(data["controls"], dtype=float).reshape(-1, system.n_controls)
        traj = BeliefTrajectory(b["times"], b["means"], b["Sigma"], b["Lambda"],
                                controls=controls, dynamics=model, t0=b["t0"])
        return cls(data["mode"], system, gain, controls, traj, data.get("substeps", 10))

    def __repr__(self):
        return (f"Plan(mode={self.mode!r}, intervals={self.n_intervals}, "
                f"duration={self.duration:g})")


def _dense_positions(plan):
    """Nominal mean positions on the dense grid (the DT belief is re-gridded exactly)."""
    pos = list(plan.system.position)
    if plan.mode == "ct":
        return plan.belief.means[:, pos]
    dyn = BeliefDynamics(plan.system, plan.gain)
    start = GaussianBelief(plan.belief.means[0], plan.belief.Sigma[0], plan.belief.Lambda[0])
    return dyn.propagate(start, plan.controls, substeps=plan.substeps).means[:, pos]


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
        ``"rrt"`` or ``"sst"``.
    mode : str
        ``"ct"`` or ``"dt"``.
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
            "problem": None if self.problem is None else self.problem.to_dict(),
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
        PlanResult
        """
        from .problem import Problem

        if data.get("format") != _FORMAT:
            raise ValueError(f"data must be a saved PlanResult ({_FORMAT}); "
                             f"got format {data.get('format')!r}.")
        plan = None if data["plan"] is None else Plan.from_dict(data["plan"])
        problem = None if data["problem"] is None else Problem.from_dict(data["problem"])
        return cls(PlanStatus(data["status"]), plan, float(data["cost"]),
                   _unplain(data["stats"]), data["seed"], data["planner"], data["mode"],
                   data["params"], problem, data.get("message", ""))

    def save(self, path):
        """Write the result as JSON.

        Parameters
        ----------
        path : str or Path
            File to write.

        Returns
        -------
        Path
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
        """
        return cls.from_dict(json.loads(Path(path).read_text()))

    def __repr__(self):
        return (f"PlanResult(status={self.status.value!r}, planner={self.planner!r}, "
                f"mode={self.mode!r}, cost={self.cost:.4g}, "
                f"iterations={self.stats.get('iterations')}, nodes={self.stats.get('nodes')})")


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
