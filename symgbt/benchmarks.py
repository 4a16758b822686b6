"""The benchmark suite (design.md §4): six 2-D environments for two systems.

Workspace ``[0, 50]²``, ``P_safe = 0.1``, ``Δt = 0.5``, ``m = 10``, ``C = I``, ``R = 0.1 I``,
controls ``U = [−L, L]²`` (``L = 10`` by default), LQR weights ``I``, uniform risk, barrier
check with the default ``λ``; goal box ``[42, 48]²``. Single integrator: ``G = I``,
``Q = 0.1 I``, start ``(5, 5)``; double integrator: noise through the acceleration,
``Q = 0.1 I``, start ``(5, 5, 0, 0)``, velocity keep-in ``[−10, 10]²``; ``Σ₀ = 0.1 I``.

The suite is fixed: it is what the figures of the paper reproduction and the planner
benchmarks refer to.

A second suite, the scenes of the authors' GaussianBeliefTrees code (:data:`SCENES`:
``gbt-empty``, ``gbt-block``, ``gbt-narrow``, ``gbt-underwater``), is where the belief depends
on the path: a measurement region with ``R = 0.1² I`` and ``R = 5² I`` outside it. Their
settings, the same for all four unless stated: single integrator in 2-D, ``Δt = 0.1``,
process noise ``0.2²`` per step (intensity ``0.4 I``), start ``Σ₀ = 2 I``, goal a disc of
radius 10 around ``(90, 90)`` (underwater: ``(10, 90)``) as the inscribed regular 16-gon,
workspace ``[0, 100]²``, controls ``[−10, 10]²`` (block and underwater ``[−20, 20]²``), edges
of 1 to 20 intervals (:func:`planner_settings`), ``P_safe = 0.05``. One deviation: the
anchor starts at ``(1, 1)`` (block ``(90, 1)``), where ``N(x̄, 2 I)`` leaves the workspace
with probability 0.24 — its workspace is not a chance constraint, symgbt's is — so the
scenes start at ``(5, 5)`` (block ``(90, 5)``), the nearest point to the anchor's with the
keep-in constraints met at the start. The anchor's controller is a fixed gain 0.7 of its
own discrete form (``d_{k+1} = (1 − 0.7) d_k`` per step); symgbt uses its LQR gains, and
:func:`anchor_gain` gives the equivalent fixed gain of each belief model.

The harness that runs planners over the suite is :mod:`symgbt.experiments`.
"""

from __future__ import annotations

import re

import numpy as np

from . import formulas, models
from ._validation import as_positive
from .belief import GaussianBelief
from .errors import ArgumentError
from .geometry import Box, Polytope
from .problem import Problem
from .robots import ROBOTS
from .sensing import Sensing, SensingRegion
from .settings import CheckSettings
from .systems import double_integrator, single_integrator

__all__ = ["problem", "names", "scene_names", "describe", "planner_settings", "anchor_gain",
           "detour", "two_gains", "regular_polygon", "temporal",
           "ENVIRONMENTS", "SCENES", "SYSTEMS", "ROBOT_SETTINGS", "BUILDING_HEIGHTS",
           "TEMPORAL_TASKS", "TASK_REGIONS", "SCENE_SST_RADII", "blocking_box"]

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

#: The GaussianBeliefTrees scenes: obstacles and the measurement region, boxes as
#: ``((x_lo, x_hi), (y_lo, y_hi))``; start, goal centre and control limit.
SCENES = {
    "gbt-empty": dict(obstacles=[], region=((-20, -10), (-20, -10)), start=(5, 5),
                      goal=(90, 90), limit=10.0,
                      description="no obstacle; the measurement region lies outside the "
                                  "workspace (bad sensing everywhere)"),
    "gbt-block": dict(obstacles=[((30, 90), (50, 80))], region=((0, 50), (0, 30)),
                      start=(90, 5), goal=(90, 90), limit=20.0,
                      description="a block between start and goal; good sensing at the "
                                  "lower left"),
    "gbt-narrow": dict(obstacles=[((0, 43), (50, 80)), ((50, 100), (50, 80))],
                       region=((50, 100), (0, 30)), start=(5, 5), goal=(90, 90), limit=10.0,
                       description="a 7-wide passage; good sensing at the lower right"),
    "gbt-underwater": dict(obstacles=[((0, 85), (50, 70))], region=None, start=(5, 5),
                           goal=(10, 90), limit=20.0,
                           description="a long wall; no good sensing in the workspace"),
}

#: Sensor noise of the scenes: standard deviation inside the region and outside it.
_SCENE_NOISE = (0.1, 5.0)

#: The two systems of the suite.
SYSTEMS = ("single_integrator", "double_integrator")

#: The built-in nonlinear robots the environments are also posed for: start, start
#: covariance, control set ``(lo, hi)``; the fixed-wing flies the environment's blocks as
#: buildings in a 3-D workspace (:data:`BUILDING_HEIGHTS`).
ROBOT_SETTINGS = {
    "unicycle": dict(start=(5.0, 5.0, np.pi / 4), cov=(0.1, 0.1, 0.01),
                     controls=((0.0, -1.5), (5.0, 1.5))),
    "kinematic_car": dict(start=(5.0, 5.0, np.pi / 4), cov=(0.1, 0.1, 0.01),
                          controls=((0.0, -0.6), (5.0, 0.6))),
    "fixed_wing": dict(start=(5.0, 5.0, 5.0, np.pi / 4), cov=(0.1, 0.1, 0.1, 0.01),
                       controls=((2.0, -1.0, -2.0), (6.0, 1.0, 2.0))),
}

#: Heights of the buildings of the 3-D environments, in the order of each environment's
#: blocks (cycled); the workspace is ``[0, 50]² × [0, 20]`` and the goal
#: ``[42, 48]² × [2, 12]``, so the tall ones must be flown around and the low ones may be
#: flown over.
BUILDING_HEIGHTS = (20.0, 9.0, 20.0, 6.0, 14.0, 20.0, 11.0)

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


def scene_names():
    """The GaussianBeliefTrees scene names (:data:`SCENES`)."""
    return list(SCENES)


def planner_settings(name, planner=None):
    """The planner parameters a problem of the suites is meant to be solved with.

    Parameters
    ----------
    name : str
        An environment or scene name.
    planner : str, optional
        The planner (:func:`symgbt.planners.planner`'s names): its own parameters too.

    Returns
    -------
    dict
        Empty for the environments (the planners' defaults). For the scenes, the anchor's
        settings: ``max_steps=20`` (edges of 1 to 20 measurement intervals) and, for
        ``"sst"``, its radii :data:`SCENE_SST_RADII` (δ_BN = 5, δ_s = 1; SST's defaults
        scale with the workspace, 7.1 and 3.5 here).
    """
    _check_name(name)
    if name not in SCENES:
        return {}
    return {"max_steps": 20, **(SCENE_SST_RADII if planner == "sst" else {})}


#: SST's selection and pruning radii in the anchor's configuration of every scene. Against
#: SST's defaults there (``benchmarks/bench_sst_radii.py``): first solutions sooner, a
#: higher cost after 5 s (more witnesses to fill), about the same after 20 s.
SCENE_SST_RADII = {"selection_radius": 5.0, "pruning_radius": 1.0}


def anchor_gain(mode, dt=0.1, gain=0.7):
    """The fixed gain of a belief model equivalent to the anchor's discrete gain.

    The anchor's single integrator takes, per step of ``Δt``, ``d_{k+1} = (1 − g) d_k`` for
    the deviation of the estimate from the nominal. symgbt's DT model holds
    ``u = −K_d d_k`` over the step, ``d_{k+1} = (I − Δt K_d) d_k``, so ``K_d = (g / Δt) I``;
    its CT model feeds back continuously, ``d(t_k + Δt) = e^{−KΔt} d_k``, so
    ``K = (−ln(1 − g) / Δt) I``. For ``g = 0.7``, ``Δt = 0.1``: ``K_d = 7 I``, ``K = 12.04 I``
    (symgbt's LQR gains are ``K = I`` and ``K_d ≈ 0.95 I``). The CT gain goes into a scene
    by ``problem.replace(gain=anchor_gain("ct"))``; the DT one into a model,
    ``sg.models.model(problem, "dt", gain=anchor_gain("dt"))`` (the planners build the DT
    model with its default gain). The anchor has no control chance constraint: with its
    gain the control spread after the first update, ``c K sqrt(Λ)`` ≈ 12 on the CT model,
    exceeds the scenes' control bound 10, and no plan leaves the start.

    Parameters
    ----------
    mode : str
        The belief model (:data:`symgbt.models.MODES`): its feedback held over each
        interval (``"dt"``) or continuous (``"ct"``).
    dt : float
        The scenes' measurement interval.
    gain : float
        The anchor's gain ``g`` in (0, 1).

    Returns
    -------
    ndarray, shape (2, 2)
    """
    held = models.model_class(mode).can("held_feedback")
    if isinstance(gain, bool) or not (isinstance(gain, float | int) and 0 < gain < 1):
        raise ArgumentError(f"gain must lie in (0, 1); got {gain!r}.", "gain")
    k = gain / dt if held else -np.log1p(-gain) / dt
    return k * np.eye(2)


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
    return SCENES[name]["description"] if name in SCENES else _DESCRIPTIONS[name]


def _check_name(name):
    if name not in ENVIRONMENTS and name not in SCENES:
        raise ArgumentError(f"name must be one of {names() + scene_names()}; got {name!r}.",
                            "name")


def _box(spec):
    (x0, x1), (y0, y1) = spec
    return Box([x0, y0], [x1, y1])


def _scene(name):
    sc = SCENES[name]
    good, bad = _SCENE_NOISE
    sys_ = single_integrator(dt=0.1, process_noise=0.4, measurement_noise=bad ** 2)
    regions = [] if sc["region"] is None else [SensingRegion(_box(sc["region"]),
                                                             good ** 2 * np.eye(2))]
    sensing = Sensing(regions, outside=bad ** 2 * np.eye(2))
    L = sc["limit"]
    prob = Problem(
        sys_, GaussianBelief(list(map(float, sc["start"])), 2.0 * np.eye(2)),
        [_box(o) for o in sc["obstacles"]],
        goal=regular_polygon(sc["goal"], 10.0, 16),
        bounds=Box([0.0, 0.0], [100.0, 100.0]),
        control_bounds=Box([-L, -L], [L, L]),
        p_safe=0.05, settings=CheckSettings(), sensing=sensing,
    )
    models.model(prob, "ct").check_feasible()
    return prob


def regular_polygon(center, radius, sides):
    """The regular polygon with ``sides`` faces inscribed in a disc.

    Parameters
    ----------
    center : array_like, shape (2,)
        The disc's centre.
    radius : float
        Its radius (the polygon's vertices lie on the circle).
    sides : int
        Number of faces (>= 3).

    Returns
    -------
    Polytope
    """
    th = 2 * np.pi * (np.arange(sides) + 0.5) / sides
    H = np.stack([np.cos(th), np.sin(th)], axis=1)
    c = np.asarray(center, dtype=float)
    return Polytope(H, H @ c + radius * np.cos(np.pi / sides))


def problem(name, system="single_integrator", control_limit=10.0):
    """A problem of the benchmark suite.

    Parameters
    ----------
    name : str
        ``"env1"`` … ``"env6"``, or a scene ``"gbt-empty"``, ``"gbt-block"``,
        ``"gbt-narrow"``, ``"gbt-underwater"`` (its own system and settings; ``system`` and
        ``control_limit`` then do not apply).
    system : {"single_integrator", "double_integrator", "unicycle", "kinematic_car", "fixed_wing"}
        The robot: one of the suite's integrators or a built-in nonlinear robot
        (:data:`ROBOT_SETTINGS`: same workspace, obstacles, goal and ``P_safe``, the robot's
        own start and controls; the fixed-wing in 3-D among buildings).
    control_limit : float
        Half-width ``L`` of the control box ``U = [−L, L]²`` of the integrators (10 in the
        suite; 1 is the paper's Figure 3 variant, for the single integrator only).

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
    if name in SCENES:
        return _scene(name)
    if system in ROBOT_SETTINGS:
        return _robot_problem(name, system)
    if system not in SYSTEMS:
        raise ArgumentError(f"system must be one of {SYSTEMS + tuple(ROBOT_SETTINGS)}; got "
                            f"{system!r}.", "system")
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
        settings=CheckSettings(),
    )
    models.model(prob, "ct").check_feasible()
    return prob


def _robot_problem(name, robot):
    cfg = ROBOT_SETTINGS[robot]
    sys_ = ROBOTS[robot]()
    start = GaussianBelief(list(cfg["start"]), np.diag(cfg["cov"]))
    blocks = ENVIRONMENTS[name]
    if len(sys_.position) == 3:
        obstacles = [Box([x[0], y[0], 0.0], [x[1], y[1], BUILDING_HEIGHTS[i % 7]])
                     for i, (x, y) in enumerate(blocks)]
        goal, bounds = Box([42.0, 42.0, 2.0], [48.0, 48.0, 12.0]), Box([0.0] * 3,
                                                                       [50.0, 50.0, 20.0])
    else:
        obstacles = [Box([x[0], y[0]], [x[1], y[1]]) for x, y in blocks]
        goal, bounds = Box([42.0, 42.0], [48.0, 48.0]), Box([0.0, 0.0], [50.0, 50.0])
    lo, hi = cfg["controls"]
    return Problem(sys_, start, obstacles, goal=goal, bounds=bounds,
                   control_bounds=Box(list(lo), list(hi)), p_safe=0.1,
                   settings=CheckSettings())


def detour(sensing=True):
    """A problem that needs the belief: the direct route crosses the dark, a detour is lit.

    A single integrator (``Δt = 0.2``, ``Q = 0.5 I``, ``R = 0.01 I``) goes from ``(5, 20)``
    to the goal ``[52, 58] × [17, 23]`` through a wall at ``x ∈ [25, 35]`` with two gaps 4
    wide: the direct one at ``y ∈ [18, 22]`` and one at ``y ∈ [32, 36]``. The sensor works
    left of ``x = 20``, right of ``x = 40`` and above ``y = 28``; nowhere else (the middle
    of the map below ``y = 28``, the direct gap in it). Without measurements the spread
    grows by ``Q`` per second: crossing the 20 dark units takes at least 2 s, and the spread
    it builds leaves no room in a 4-wide gap at ``P_safe = 0.1``; the upper gap is lit.

    Parameters
    ----------
    sensing : bool
        False gives the same problem measured everywhere (the direct route is then fine).

    Returns
    -------
    Problem
    """
    s = single_integrator(dt=0.2, process_noise=0.5, measurement_noise=0.01)
    good = 0.01 * np.eye(2)
    sens = Sensing([SensingRegion(Box([0.0, 28.0], [60.0, 40.0]), good),
                    SensingRegion(Box([0.0, 0.0], [20.0, 40.0]), good),
                    SensingRegion(Box([40.0, 0.0], [60.0, 40.0]), good)], outside=None)
    return Problem(
        s, GaussianBelief([5.0, 20.0], 0.05 * np.eye(2)),
        [Box([25.0, 0.0], [35.0, 18.0]), Box([25.0, 22.0], [35.0, 32.0]),
         Box([25.0, 36.0], [35.0, 40.0])],
        goal=Box([52.0, 17.0], [58.0, 23.0]), bounds=Box([0.0, 0.0], [60.0, 40.0]),
        control_bounds=Box([-10.0, -10.0], [10.0, 10.0]), p_safe=0.1,
        sensing=sens if sensing else None)


def two_gains(gains=(4.0, 0.04)):
    """A problem that needs a gain per edge: a gentle one to start, a firm one to pass.

    A single integrator (``Δt = 0.1``, ``Q = 0.4 I``, ``R = 0.01 I``) starts at ``(5, 10)``
    with ``Σ₀ = 2 I`` and must pass a gap 2 wide in a wall at ``x ∈ [18, 22]`` to the goal
    ``[33, 37] × [8, 12]``, with controls ``[−10, 10]²`` and ``P_safe = 0.05``. The gains
    are LQR weights ``ρ`` (``K = ρ^{−1/2} I`` here): the first update leaves ``Λ ≈ 2 I``, so
    the firm gain (``ρ = 0.04``, ``K = 5 I``) spreads the control past its bounds at the
    start, while the gentle one (``ρ = 4``, ``K = 0.5 I``) settles at ``Λ ≈ Q / 2K`` and
    leaves a state spread too wide for the gap. A plan starts gently and switches.

    Parameters
    ----------
    gains : sequence
        ``CheckSettings(gains=...)``; one entry gives a fixed gain.

    Returns
    -------
    Problem
    """
    s = single_integrator(dt=0.1, process_noise=0.4, measurement_noise=0.01)
    return Problem(
        s, GaussianBelief([5.0, 10.0], 2.0 * np.eye(2)),
        [Box([18.0, 0.0], [22.0, 9.0]), Box([18.0, 11.0], [22.0, 20.0])],
        goal=Box([33.0, 8.0], [37.0, 12.0]), bounds=Box([0.0, 0.0], [40.0, 20.0]),
        control_bounds=Box([-10.0, -10.0], [10.0, 10.0]), p_safe=0.05,
        settings=CheckSettings(gains=list(gains)))


#: Regions of the temporal-logic tasks on env1 (workspace ``[0, 50]²``, the obstacle
#: ``[17, 33]²``, the start at ``(5, 5)``): stations ``A`` (upper left), ``B`` (lower right,
#: where the sample is taken), the charger ``C`` (upper right), the base ``P`` around the
#: start, the dark corridor ``D`` right of the obstacle and the band ``W`` across the right
#: side.
TASK_REGIONS = {"A": ((5, 12), (35, 45)), "B": ((40, 48), (5, 12)), "C": ((38, 48), (38, 48)),
                "P": ((2, 12), (2, 12)), "D": ((34, 40), (14, 36)), "W": ((36, 50), (20, 26))}

#: The temporal-logic tasks on env1, by name: a sequence with deadlines (A within 15 s, B
#: within 40 s, out of the dark corridor for the first 25 s), reach-and-stay (the charger
#: within 20 s, then 5 s in it), a patrol (back at the base every 12 s for 20 s, A visited
#: within 20 s) and "avoid the band until the sample is taken" (``U``), then the charger.
TEMPORAL_TASKS = {
    "sequence": "F[0,15] A & F[0,40] B & G[0,25] !D",
    "reach_and_stay": "F[0,20] G[0,5] C",
    "patrol": "G[0,20] F[0,12] P & F[0,20] A",
    "until": "!W U[0,30] B & F[0,45] C",
}


def temporal(name, system="single_integrator", control_limit=10.0, time_scale=1.0):
    """env1 with one of the :data:`TEMPORAL_TASKS` (its regions from :data:`TASK_REGIONS`).

    Parameters
    ----------
    name : str
        A key of :data:`TEMPORAL_TASKS`.
    system : str
        As for :func:`problem`.
    control_limit : float
        As for :func:`problem`.
    time_scale : float
        Every window's times multiplied by it (:func:`symgbt.formulas.stretched`): the
        deadlines are the single integrator's (14 m/s at the corner of its control set);
        the unicycle, at 5 m/s less its feedback's spread, needs about 2.

    Returns
    -------
    Problem
    """
    from .tasks import TemporalTask

    if name not in TEMPORAL_TASKS:
        raise ArgumentError(f"name must be one of {sorted(TEMPORAL_TASKS)}; got {name!r}.",
                            "name")
    text = TEMPORAL_TASKS[name]
    regions = {k: Box([x[0], y[0]], [x[1], y[1]]) for k, (x, y) in TASK_REGIONS.items()
               if re.search(rf"\b{k}\b", text)}
    base = problem("env1", system=system, control_limit=control_limit)
    if len(base.system.position) != 2:
        raise ArgumentError(f"system must move in the plane for the temporal tasks of env1; "
                            f"got {system!r}.", "system")
    scale = as_positive("time_scale", time_scale)
    f = text if scale == 1.0 else formulas.stretched(formulas.formula(text, regions), scale)
    return base.replace(task=TemporalTask(f, regions))


def blocking_box(plan, fraction=0.55, half_size=2.0):
    """A box across a plan's path: centred on its nominal position at ``fraction`` of its
    duration (an obstacle to reveal while it is flown, :func:`symgbt.execute`).

    Parameters
    ----------
    plan : Plan
        The plan.
    fraction : float
        Where along its duration, in (0, 1).
    half_size : float
        Half the box's side.

    Returns
    -------
    Box
    """
    if not 0 < fraction < 1:
        raise ArgumentError(f"fraction must lie in (0, 1); got {fraction!r}.", "fraction")
    if not half_size > 0:
        raise ArgumentError(f"half_size must be positive; got {half_size!r}.", "half_size")
    b = plan.belief
    k = int(round(fraction * (len(b) - 1)))
    c = b.means[k, list(plan.system.position)]
    return Box(c - half_size, c + half_size)
