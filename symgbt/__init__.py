"""symgbt: continuous-time Gaussian belief trees for motion planning under uncertainty.

``import symgbt as sg`` gives the names a user needs; implementation details live in
private modules. The data flow one way: a :class:`Problem` (a declaration) is read by a
belief model (:mod:`symgbt.models`), a planner asks the model and returns a
:class:`PlanResult` with a :class:`Plan`, which :func:`refine` shortens by convex
programming and :func:`certify` proves (or not),
:mod:`symgbt.montecarlo` simulates and :mod:`symgbt.plotting` draws.
"""

from . import (
    barriers,
    baselines,
    benchmarks,
    certificate,
    constraints,
    errors,
    execution,
    experiments,
    formulas,
    geometry,
    io,
    kernels,
    models,
    montecarlo,
    planners,
    plotting,
    problem,
    refinement,
    robots,
    sensing,
    settings,
    stl,
    tasks,
)
from ._version import __version__
from .belief import BeliefTrajectory, GaussianBelief, wasserstein2
from .certificate import Certificate, certify
from .dynamics import BeliefDynamics, DiscreteBeliefDynamics, FlowTables, NonlinearBeliefDynamics
from .execution import Executor, Replanning, Run, execute
from .geometry import Box, Polytope
from .kernels import IntervalKernel
from .plan import Plan, PlanResult, PlanStatus
from .planners import RRBT, RRT, SST, plan
from .problem import Problem
from .refinement import RefineResult, RefineStatus, refine
from .robots import fixed_wing, kinematic_car, unicycle
from .sensing import Schedule, Sensing, SensingRegion
from .settings import CheckSettings
from .systems import (
    LinearSystem,
    NonlinearSystem,
    dlqr_gain,
    double_integrator,
    lqr_gain,
    single_integrator,
)
from .tasks import ReachGoal, Task, TemporalTask

__all__ = [
    "__version__",
    "LinearSystem",
    "single_integrator",
    "double_integrator",
    "NonlinearSystem",
    "unicycle",
    "kinematic_car",
    "fixed_wing",
    "NonlinearBeliefDynamics",
    "lqr_gain",
    "dlqr_gain",
    "GaussianBelief",
    "BeliefTrajectory",
    "wasserstein2",
    "BeliefDynamics",
    "DiscreteBeliefDynamics",
    "FlowTables",
    "Polytope",
    "Box",
    "IntervalKernel",
    "Problem",
    "CheckSettings",
    "Task",
    "ReachGoal",
    "TemporalTask",
    "plan",
    "RRT",
    "SST",
    "RRBT",
    "Plan",
    "PlanResult",
    "PlanStatus",
    "Executor",
    "Replanning",
    "Run",
    "execute",
    "certify",
    "Certificate",
    "refine",
    "RefineResult",
    "RefineStatus",
    "Sensing",
    "SensingRegion",
    "Schedule",
    "benchmarks",
    "certificate",
    "refinement",
    "sensing",
    "settings",
    "tasks",
    "stl",
    "formulas",
    "baselines",
    "robots",
    "constraints",
    "experiments",
    "io",
    "models",
    "planners",
    "montecarlo",
    "execution",
    "plotting",
    "problem",
    "barriers",
    "geometry",
    "kernels",
    "errors",
]
