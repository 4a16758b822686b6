"""Plans and planning results, with saving and loading that never pickles.

A :class:`Plan` is what a controller executes: one nominal control per measurement interval
from ``t0 = 0``, the feedback gain, the name of the belief model it was checked with
(:mod:`symgbt.models`), and the expected belief along it. A :class:`PlanResult` adds the
status of the search, the cost and the statistics. Both save to JSON (floats written with
``repr``, so a round trip is exact).
"""

from __future__ import annotations

import enum
import json
from pathlib import Path

import numpy as np

from . import models
from ._validation import as_array
from .belief import BeliefTrajectory
from .errors import ArgumentError, ArgumentTypeError
from .io import problem_from_dict, problem_to_dict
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
    mode : str
        The name of the belief model the plan was checked with (:data:`symgbt.models.MODES`).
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
        self._model = models.model_class(mode)
        if not isinstance(system, LinearSystem):
            raise ArgumentTypeError(
                f"system must be a LinearSystem; got {type(system).__name__}.", "system")
        self.mode = mode
        self.system = system
        self.gain = as_array("gain", gain, shape=(system.n_controls, system.n_states))
        self.controls = as_array("controls", controls, shape=(None, system.n_controls))
        if not isinstance(belief, BeliefTrajectory):
            raise ArgumentTypeError(
                f"belief must be a BeliefTrajectory; got {type(belief).__name__}.", "belief")
        self.belief = belief
        self.substeps = int(substeps)

    @classmethod
    def from_model(cls, model, controls):
        """The plan of ``controls`` under a belief model, from its problem's start.

        Parameters
        ----------
        model : BeliefModel
            The model (:func:`symgbt.models.model`).
        controls : array_like, shape (k, m)
            Nominal controls.

        Returns
        -------
        Plan
        """
        m = model.system.n_controls
        controls = np.zeros((0, m)) if np.size(controls) == 0 else \
            as_array("controls", controls, shape=(None, m))
        return cls(model.mode, model.system, model.gain, controls, model.trajectory(controls),
                   model.substeps)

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
        dynamics = models.model_class(data["mode"]).belief_dynamics(system, gain)
        b = data["belief"]
        controls = np.array(data["controls"], dtype=float).reshape(-1, system.n_controls)
        traj = BeliefTrajectory(b["times"], b["means"], b["Sigma"], b["Lambda"],
                                controls=controls, dynamics=dynamics, t0=b["t0"])
        return cls(data["mode"], system, gain, controls, traj, data.get("substeps", 10))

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
            As produced by :meth:`to_dict`.

        Returns
        -------
        PlanResult
        """
        if not isinstance(data, dict) or data.get("format") != _FORMAT:
            got = data.get("format") if isinstance(data, dict) else type(data).__name__
            raise ArgumentError(f"data must be a saved PlanResult ({_FORMAT}); "
                                f"got format {got!r}.", "data")
        plan = None if data["plan"] is None else Plan.from_dict(data["plan"])
        problem = None if data["problem"] is None else problem_from_dict(data["problem"])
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
