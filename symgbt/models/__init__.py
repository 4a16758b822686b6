"""Belief models: the seam between a problem and everything that plans or simulates on it.

``mode`` is the public name of a model (``sg.plan(problem, mode="ct")``, ``plan.mode``);
:func:`model` turns it into a model object, and this is the only place that looks at it.

* ``"ct"``: :class:`ContinuousLTI`, the continuous-time hybrid belief of an LTI system,
  checked at every grid point (the paper's CT-GBT);
* ``"dt"``: :class:`DiscreteLTI`, the discrete-time baseline, checked at measurement times.

For a :class:`~symgbt.NonlinearSystem`, ``"ct"`` is :class:`ContinuousNonlinear`, the belief
linearised along the nominal, and ``"dt"`` :class:`DiscreteNonlinear`, the discrete EKF
baseline (:mod:`symgbt.models.nonlinear`).
"""

from __future__ import annotations

from .._docs import shared
from ..errors import ArgumentError
from ..systems import NonlinearSystem
from ._affine import AffineBelief
from ._base import CAPABILITIES, BeliefModel
from ._check import CheckResult, Passage
from ._loop import ClosedLoop, LTIClosedLoop
from ._loop_nonlinear import NonlinearClosedLoop
from ._online import Controller, ExtendedFilter, LinearFilter, LinearPlant, NonlinearPlant
from ._order import BeliefMetric, loewner_orders
from .lti import ContinuousLTI, DiscreteLTI
from .nonlinear import ContinuousNonlinear, DiscreteNonlinear

__all__ = ["AffineBelief", "BeliefMetric", "BeliefModel", "CAPABILITIES", "CheckResult",
           "ClosedLoop", "Controller", "ExtendedFilter", "LinearFilter", "LinearPlant",
           "NonlinearPlant", "ContinuousLTI", "ContinuousNonlinear", "DiscreteLTI",
           "DiscreteNonlinear", "LTIClosedLoop", "NonlinearClosedLoop", "Passage",
           "MODES", "loewner_orders", "model", "model_class", "plan_model"]

_MODELS = {cls.mode: cls for cls in (ContinuousLTI, DiscreteLTI)}
_NONLINEAR = {cls.mode: cls for cls in (ContinuousNonlinear, DiscreteNonlinear)}

#: The names of the belief models.
MODES = tuple(_MODELS)


def model_class(mode, system=None):
    """The belief-model class of a mode name (for a system).

    Parameters
    ----------
    mode : str
        One of :data:`MODES`.
    system : LinearSystem or NonlinearSystem, optional
        The system; a linear one by default.

    Returns
    -------
    type
        A subclass of :class:`BeliefModel`.
    """
    if isinstance(system, NonlinearSystem):
        if mode in _MODELS and mode not in _NONLINEAR:
            raise ArgumentError(f"mode must be one of {tuple(_NONLINEAR)} for a nonlinear "
                                f"system (the belief linearised along the nominal has no "
                                f"{mode!r} model); got {mode!r}.", "mode")
        table = _NONLINEAR
    else:
        table = _MODELS
    try:
        return table[mode]
    except (KeyError, TypeError):
        raise ArgumentError(f"mode must be one of {MODES}; got {mode!r}.", "mode") from None


@shared
def plan_model(problem, plan, backend="auto", settings=None):
    """The belief model a plan was made with: its mode, its gains (those it chose from, for
    a model with a fixed gain or a choice of them; a model that designs its gain on every
    interval designs them again, the same).

    {problem}
    plan : Plan
        A plan of it.
    backend : {"auto", "jit", "sx"}
        Kernel backend.
    settings : CheckSettings, optional
        How it checks; the plan's own, else the problem's with the plan's sub-steps
        (:meth:`symgbt.Plan.settings_for`) by default.

    Returns
    -------
    model : BeliefModel
    index : ndarray of int, shape (k,)
        The gain index of each interval in ``model.gains``.
    """
    cls = model_class(plan.mode, problem.system)
    settings = plan.settings_for(problem) if settings is None else settings
    if cls.can("designs_gains"):
        model = cls(problem, backend=backend, settings=settings)
        return model, model.gain_index(plan)
    gains, index = plan.gain_choices()
    return cls(problem, gain=gains, backend=backend, settings=settings.replace(gains=None)), index


@shared
def model(problem, mode="ct", gain=None, backend="auto", settings=None):
    """The belief model of ``problem`` named by ``mode``.

    Building it is cheap: the compiled kernel is loaded on the first check. Call
    :meth:`BeliefModel.check_feasible` to learn early whether the model admits any plan.

    {problem}
    mode : str
        One of :data:`MODES`.
    gain : array_like, shape (m, n), optional
        Feedback gain; the model's default (the problem's gain for ``"ct"``, the discrete
        LQR gain for ``"dt"``).
    backend : {"auto", "jit", "sx"}
        Backend of the compiled interval kernel.
    settings : CheckSettings, optional
        How it checks (sub-steps, risk, check kind, barrier rate, gain choices); the
        problem's by default.

    Returns
    -------
    BeliefModel
    """
    return model_class(mode, problem.system)(problem, gain=gain, backend=backend,
                                             settings=settings)
