"""Belief-space planners: GBT-RRT, GBT-SST and RRBT, their tree storage and stop conditions."""

from .._docs import shared
from ..errors import ArgumentError, ArgumentTypeError
from ._base import TreePlanner
from ._planner import Planner
from ._tree import BeliefTree
from .rrbt import RRBT
from .rrt import RRT
from .sst import SST
from .termination import (
    AllOf,
    AnyOf,
    CostReached,
    FirstSolution,
    IterationLimit,
    SearchState,
    StopCondition,
    TimeLimit,
)

__all__ = ["RRT", "SST", "RRBT", "Planner", "TreePlanner", "BeliefTree", "StopCondition",
           "SearchState", "TimeLimit", "IterationLimit", "FirstSolution", "CostReached", "AnyOf",
           "AllOf", "planner", "plan", "PLANNERS", "OMPL_PLANNERS"]

_PLANNERS = {"rrt": RRT, "sst": SST, "rrbt": RRBT}

#: The planners by name.
PLANNERS = tuple(_PLANNERS)
#: OMPL's control planners by name (:mod:`symgbt.planners.ompl`, the extra ``symgbt[ompl]``).
OMPL_PLANNERS = tuple(f"ompl:{a}" for a in ("RRT", "SST", "KPIECE1", "PDST", "EST"))


def planner(name, **params):
    """A planner by name.

    Parameters
    ----------
    name : {"rrt", "sst", "rrbt"} or "ompl:<name>"
        Planner name: symgbt's, or one of OMPL's control planners (:data:`OMPL_PLANNERS`,
        :class:`symgbt.planners.ompl.OMPLPlanner`).
    **params
        Its parameters.

    Returns
    -------
    TreePlanner
    """
    return _by_name(name, params)


@shared
def plan(problem, planner="rrt", mode="ct", seed=None, time_limit=30.0, max_iterations=None,
         stop=None, callback=None, callback_every=100, warm_start=None, **params):
    """Plan on ``problem``: the one-call entry point.

    {problem}
    planner : {"rrt", "sst", "rrbt"}, "ompl:<name>" or Planner
        The planner, by name (then ``params`` are its parameters) or as an instance:
        symgbt's, or one of OMPL's control planners (``"ompl:KPIECE1"``,
        :data:`OMPL_PLANNERS`; the extra ``symgbt[ompl]``).
    mode : str
        The belief model (:data:`symgbt.models.MODES`): ``"ct"`` (continuous-time checks on
        the dense grid) or ``"dt"`` (the discrete-time baseline).
    seed : int or numpy.random.Generator, optional
        Randomness of the search.
    time_limit : float, optional
        Wall-clock budget in seconds (default 30). RRT stops earlier at the first solution;
        SST and RRBT use the whole budget.
    max_iterations : int, optional
        Iteration budget.
    stop : StopCondition, optional
        Replaces the planner's default stop condition (the budgets still apply).
    callback : callable, optional
        ``callback(iteration, nodes, best_cost, elapsed)``; returning True stops.
    callback_every : int
        Iterations between callbacks.
    warm_start : Plan, array_like of shape (k, m), or a list of them, optional
        Controls followed from the start first, their valid intervals the tree's first
        branch (:meth:`TreePlanner.solve`).
    **params
        Planner parameters (only with a planner given by name).

    Returns
    -------
    PlanResult
    """
    if isinstance(planner, Planner):
        if params:
            raise ArgumentTypeError(f"params must be empty when planner is an instance; got "
                                    f"{sorted(params)} (use planner.set_params).", "params")
        algo = planner
    else:
        algo = _by_name(planner, params)
    return algo.solve(problem, mode=mode, seed=seed, stop=stop, time_limit=time_limit,
                      max_iterations=max_iterations, callback=callback,
                      callback_every=callback_every, warm_start=warm_start)


def _by_name(name, params):
    if isinstance(name, str) and name.startswith("ompl:"):
        from .ompl import OMPLPlanner  # ompl itself is imported by the search
        return OMPLPlanner(name[len("ompl:"):], **params)
    try:
        cls = _PLANNERS[name]
    except (KeyError, TypeError):
        raise ArgumentError(f"planner must be one of {sorted(_PLANNERS)}, 'ompl:<name>' "
                            f"({list(OMPL_PLANNERS)}) or a Planner; got {name!r}.",
                            "planner") from None
    return cls(**params)
