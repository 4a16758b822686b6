"""The benchmark suite (design.md §4): six 2-D environments for two systems.

Workspace ``[0, 50]²``, ``P_safe = 0.1``, ``Δt = 0.5``, ``m = 10``, ``C = I``, ``R = 0.1 I``,
controls ``U = [−L, L]²`` (``L = 10`` by default), LQR weights ``I``, uniform risk, barrier
check with the default ``λ``; goal box ``[42, 48]²``. Single integrator: ``G = I``,
``Q = 0.1 I``, start ``(5, 5)``; double integrator: noise through the acceleration,
``Q = 0.1 I``, start ``(5, 5, 0, 0)``, velocity keep-in ``[−10, 10]²``; ``Σ₀ = 0.1 I``.

The suite is fixed: it is what the figures of the paper reproduction and the planner
benchmarks refer to.

The harness that runs planners over the suite is :mod:`symgbt.experiments`.
"""

from __future__ import annotations

import numpy as np

from . import models
from .belief import GaussianBelief
from .errors import ArgumentError
from .geometry import Box
from .problem import Problem
from .systems import double_integrator, single_integrator

__all__ = ["problem", "names", "describe", "ENVIRONMENTS", "SYSTEMS"]

#: Obstacles of each environment, boxes as ``((x_lo, x_hi), (y_lo, y_hi))``.
ENVIRONMENTS = {
    "env1": [((17, 33), (17, 33))],
    "env2": [((10, 21), (23, 40)), ((27, 40), (8, 25))],
    "env3": [((0, 30), (23, 27)), ((38, 50), (23, 27))],
    "env4": [((8, 14), (12, 18)), ((20, 26), (4, 12)), ((18, 24), (20, 28)),
             ((32, 40), (14, 22)), ((10, 18), (34, 42)), ((28, 36), (30, 38)),
             ((40, 46), (28, 34))],
    "env5": [((0, 38), (14, 17)), ((12, 50), (31, 34))],
    "env6": [((0, 23.5), (22, 28)), ((26.5, 50), (22, 28))],
}

#: The two systems of the suite.
SYSTEMS = ("single_integrator", "double_integrator")

_DESCRIPTIONS = {
    "env1": "one central block",
    "env2": "two offset blocks",
    "env3": "a wall with a wide gap",
    "env4": "clutter of seven blocks",
    "env5": "zig-zag between two walls",
    "env6": "a narrow passage (3 units wide)",
}


def names():
    """The environment names, ``["env1", ..., "env6"]``."""
    return list(ENVIRONMENTS)


def describe(name):
    """A one-line description of an environment.

    Parameters
    ----------
    name : str
        Environment name.

    Returns
    -------
    str
    """
    _check_name(name)
    return _DESCRIPTIONS[name]


def _check_name(name):
    if name not in ENVIRONMENTS:
        raise ArgumentError(f"name must be one of {names()}; got {name!r}.", "name")


def problem(name, system="single_integrator", control_limit=10.0):
    """A problem of the benchmark suite.

    Parameters
    ----------
    name : str
        ``"env1"`` … ``"env6"``.
    system : {"single_integrator", "double_integrator"}
        The robot.
    control_limit : float
        Half-width ``L`` of the control box ``U = [−L, L]²`` (10 in the suite; 1 is the
        paper's Figure 3 variant, for the single integrator only).

    Returns
    -------
    Problem

    Raises
    ------
    InfeasibleControlError
        When ``control_limit`` leaves the continuous-time feedback no room (the double
        integrator with ``control_limit = 1``).
    """
    _check_name(name)
    if system not in SYSTEMS:
        raise ArgumentError(f"system must be one of {SYSTEMS}; got {system!r}.", "system")
    try:
        L = float(control_limit)
    except (TypeError, ValueError):
        L = float("nan")
    if isinstance(control_limit, bool) or not np.isfinite(L) or L <= 0:
        raise ArgumentError(f"control_limit must be a positive number; got {control_limit!r}.",
                            "control_limit")
    if system == "single_integrator":
        sys_ = single_integrator(dt=0.5, process_noise=0.1, measurement_noise=0.1)
        start = GaussianBelief([5.0, 5.0], 0.1 * np.eye(2))
        velocity = None
    else:
        sys_ = double_integrator(dt=0.5, process_noise=0.1, measurement_noise=0.1)
        start = GaussianBelief([5.0, 5.0, 0.0, 0.0], 0.1 * np.eye(4))
        velocity = Box([-10.0, -10.0], [10.0, 10.0])
    obstacles = [Box([x[0], y[0]], [x[1], y[1]]) for x, y in ENVIRONMENTS[name]]
    prob = Problem(
        sys_, start, obstacles,
        goal=Box([42.0, 42.0], [48.0, 48.0]),
        bounds=Box([0.0, 0.0], [50.0, 50.0]),
        control_bounds=Box([-L, -L], [L, L]),
        p_safe=0.1,
        velocity_bounds=velocity,
        substeps=10,
        risk="uniform",
        check="barrier",
    )
    models.model(prob, "ct").check_feasible()
    return prob
