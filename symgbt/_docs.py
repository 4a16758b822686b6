"""Numpydoc blocks that several docstrings share, written once.

A docstring line that holds only ``{name}`` (at any indentation) is replaced, by
:func:`shared`, with the block of that name from :data:`BLOCKS`, indented like the line. The
docstrings users read (``help``, Sphinx) are the filled ones.
"""

from __future__ import annotations

import re
import textwrap

__all__ = ["BLOCKS", "shared"]

_MEAN = """\
mean : ndarray, shape (n,)
    Mean at the interval's start."""
_COVARIANCES = """\
Sigma, Lambda : ndarray, shape (n, n)
    Covariances at the interval's start (after the previous update)."""
_CONTROL = """\
u : ndarray, shape (m,)
    Nominal control."""
_PARAMETERS = "Parameters\n----------\n"

BLOCKS = {
    # the robot's filter and the true system online
    "state_flow": _PARAMETERS + """\
x : ndarray, shape (n,)
    The state (or estimate) at the start.
u : ndarray, shape (m,)
    The control, held.
tau : float
    Elapsed time, ``tau > 0``.

Returns
-------
ndarray, shape (n,)""",
    "measurement": """\
z : ndarray, shape (p,)
    The measurement.
R : ndarray, shape (p, p)
    Its noise covariance.""",
    "estimate": _PARAMETERS + """\
x : ndarray, shape (n,)
    The estimate.
P : ndarray, shape (n, n)
    Its covariance.""",
    "filter_predict": _PARAMETERS + """\
x : ndarray, shape (n,)
    The estimate.
P : ndarray, shape (n, n)
    Its covariance.
u : ndarray, shape (m,)
    The control applied, held.
tau : float
    Elapsed time, ``tau > 0``.

Returns
-------
x, P : ndarray
    Predicted.""",
    "plant_step": _PARAMETERS + """\
x : ndarray, shape (n,)
    The true state.
u : ndarray, shape (m,)
    The control, held.
tau : float
    Elapsed time, ``tau > 0``.
rng : numpy.random.Generator
    The noise's stream.

Returns
-------
ndarray, shape (n,)""",
    "at_state": _PARAMETERS + """\
x : array_like, shape (n,)
    The state.""",
    "output": _PARAMETERS + """\
x : ndarray, shape (n,)
    The true state.

Returns
-------
ndarray, shape (p,)""",
    "problem_run": _PARAMETERS + """\
problem : Problem
    The problem flown.
run : Run
    The run.""",
    "plan_time": _PARAMETERS + """\
t : float
    Time from the plan's start.""",
    # one interval of a belief model
    "interval": _PARAMETERS + "\n".join((_MEAN, _COVARIANCES, _CONTROL)),
    "mean_u": _PARAMETERS + "\n".join((_MEAN, _CONTROL)),
    "controls": _PARAMETERS + """\
controls : ndarray, shape (k, m)
    Nominal controls, one per interval.""",
    # a plan's closed loop
    "loop": _PARAMETERS + """\
problem : Problem
    The problem.
plan : Plan
    The plan.
fine_steps : int
    Fine steps per measurement interval.""",
    # belief dynamics
    "flow": _PARAMETERS + """\
belief : GaussianBelief
    The belief at the start.
u : array_like, shape (m,)
    The nominal control.
tau : float
    Elapsed time, ``0 <= tau``.

Returns
-------
GaussianBelief""",
    "gain_of_interval": """\
k : int
    The interval (named in the error).

Returns
-------
ndarray, shape (m, n)

Raises
------
ArgumentError
    When no gain stabilises the linearisation there.""",
    "propagated": _PARAMETERS + """\
b0 : GaussianBelief
    Belief at ``t0``.
u : array_like, shape (m,) or (k, m)
    Nominal controls.
steps : int, optional
    ``k`` when ``u`` is one control.""",
    "t0_schedule": """\
t0 : float
    Start time.
schedule : Schedule, optional
    The measurement covariance at each of ``t_1 .. t_k`` (None entries: no
    measurement); the system's ``R`` at every one by default.""",
    "toml_file": _PARAMETERS + """\
path : str or Path
    The file.""",
    "from_dict": _PARAMETERS + """\
data : dict
    What the matching ``to_dict`` produced.""",
    "problem": _PARAMETERS + """\
problem : Problem
    The problem.""",
    "write_path": """\
path : str or Path
    File to write.

Returns
-------
Path""",
    "nonlinear_model": _PARAMETERS + """\
problem : Problem
    A problem with a :class:`~symgbt.NonlinearSystem`.
gain : None
    Refused when given: the gains are designed per interval.""",
    # the numpy references of the kernels
    "reference_interval": """\
constraints : Constraints
    The constraints.
quantiles : array_like, shape (M,)
    ``c(δ_j)``.
mean, Sigma, Lambda : array_like
    Belief at the interval's start.
u : array_like, shape (m,)
    Nominal control.""",
    "model_plan": _PARAMETERS + """\
plan : Plan
    A plan of this model.""",
    "connect": _PARAMETERS + """\
mean : ndarray, shape (n,)
    Mean at the edge's start.
target : ndarray, shape (n,)
    Mean to reach.

Returns
-------
ndarray, shape (k, m) or None
    None when no ``k <= max_steps`` reaches ``target`` inside the tightened ``U``.""",
    # an affine belief's check points
    "at_points": _PARAMETERS + """\
X : ndarray, shape (k + 1, n)
    The interval means (:meth:`means`).
controls : ndarray, shape (k, m)
    Nominal controls.

Returns
-------
ndarray, shape (P k, n)""",
    # formulas
    "operands": _PARAMETERS + """\
args : tuple of Formula
    The operands.""",
    "formula_text": _PARAMETERS + """\
text : str
    The formula (see the module docstring).
regions : dict of str to Polytope
    The regions its atoms name (workspace coordinates).""",
    "formula_errors": """\
Raises
------
STLSyntaxError
    When ``text`` does not parse (the position and what was expected are named).
ArgumentError
    When an atom names no region or a window is empty or negative.""",
    "formula": _PARAMETERS + """\
formula : Formula
    The formula.""",
    "window": _PARAMETERS + """\
a, b : float
    The window, seconds from now.
arg : Formula
    The operand.""",
    # tasks
    "task_mean": _PARAMETERS + """\
mean : ndarray, shape (n,)
    Mean.
progress : int
    Progress state.

Returns
-------
float""",
    "model_and_plan": _PARAMETERS + """\
model : BeliefModel
    The plan's model.
plan : Plan
    The plan.""",
    "progress": _PARAMETERS + """\
progress : int
    A progress state.""",
    "progresses": _PARAMETERS + """\
progresses : ndarray of int
    Progress states of existing nodes.
progress : int
    The new node's.

Returns
-------
ndarray of bool""",
    # the planners' order of covariances
    "orders": _PARAMETERS + """\
covs : ndarray, shape (r, d, d)
    Covariances.
cov : ndarray, shape (d, d) or (r, d, d)
    The covariance they are compared with (or one for each).
tol : float
    Relative tolerance (of ``max(1, largest entry)``).

Returns
-------
over, under : ndarray of bool, shape (r,)""",
    "node_covariances": _PARAMETERS + """\
Sigma, Lambda : ndarray, shape (n, n)
    The node's covariances.

Returns
-------
float""",
    # figures
    "ax_artists": """\
ax : matplotlib Axes, optional
    Where to draw.

Returns
-------
list of matplotlib artists""",
    # the planners' dominance of nodes
    "costs": _PARAMETERS + """\
cost_a, cost_b : float
    Costs from the root.""",
    "order_tol": """\
tol : float
    Relative tolerance of the covariance order.

Returns
-------
bool""",
    "node": _PARAMETERS + """\
i : int
    Node index.""",
    "sample_key": _PARAMETERS + """\
sample_key : ndarray, shape (ns,)
    Sampled mean.""",
    "slots_mask": """\
mask : ndarray of bool, shape (size,), optional
    Only these slots.

Returns
-------
int""",
    # what every tree planner takes
    "planner_common": """\
goal_bias, max_steps, n_candidates, steer, keep_prefix, sample_cov, cost, backend : object
    As for :class:`~symgbt.RRT` (defaults 0.05, 5, 4, True, True, 0, "length", "auto").
refine, refine_allocation : object
    Refine each new best solution while searching (:func:`symgbt.refine`; the time counts
    in the budget, pruning and the stop conditions use the tree's own, unrefined, costs,
    and the result is the best refined plan), with the risks of ``refine_allocation``.
    Defaults False, "fixed".""",
}

_LINE = re.compile(r"^( *)\{(\w+)\}$", re.M)


def shared(obj):
    """Fill the shared blocks of ``obj``'s docstring (a function or a class).

    Parameters
    ----------
    obj : callable
        A function or class whose docstring names blocks as ``{name}`` lines.

    Returns
    -------
    callable
        ``obj``, its docstring filled.
    """
    if obj.__doc__:
        obj.__doc__ = _LINE.sub(lambda m: textwrap.indent(BLOCKS[m.group(2)], m.group(1)),
                                obj.__doc__)
    return obj
