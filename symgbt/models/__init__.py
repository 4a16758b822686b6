"""Belief models: the seam between a problem and everything that plans or simulates on it.

``mode`` is the public name of a model (``sg.plan(problem, mode="ct")``, ``plan.mode``);
:func:`model` turns it into a model object, and this is the only place that looks at it.

* ``"ct"``: :class:`ContinuousLTI`, the continuous-time hybrid belief of an LTI system,
  checked at every grid point (the paper's CT-GBT);
* ``"dt"``: :class:`DiscreteLTI`, the discrete-time baseline, checked at measurement times.
"""

from __future__ import annotations

from ..errors import ArgumentError
from ._base import AffineBelief, BeliefModel
from .lti import ContinuousLTI, DiscreteLTI

__all__ = ["AffineBelief", "BeliefModel", "ContinuousLTI", "DiscreteLTI", "MODES", "model",
           "model_class"]

_MODELS = {cls.mode: cls for cls in (ContinuousLTI, DiscreteLTI)}

#: The names of the belief models.
MODES = tuple(_MODELS)


def model_class(mode):
    """The belief-model class of a mode name.

    Parameters
    ----------
    mode : str
        One of :data:`MODES`.

    Returns
    -------
    type
        A subclass of :class:`BeliefModel`.
    """
    try:
        return _MODELS[mode]
    except (KeyError, TypeError):
        raise ArgumentError(f"mode must be one of {MODES}; got {mode!r}.", "mode") from None


def model(problem, mode="ct", gain=None, backend="auto"):
    """The belief model of ``problem`` named by ``mode``.

    Building it is cheap: the compiled kernel is loaded on the first check. Call
    :meth:`BeliefModel.check_feasible` to learn early whether the model admits any plan.

    Parameters
    ----------
    problem : Problem
        The problem.
    mode : str
        One of :data:`MODES`.
    gain : array_like, shape (m, n), optional
        Feedback gain; the model's default (the problem's gain for ``"ct"``, the discrete
        LQR gain for ``"dt"``).
    backend : {"auto", "jit", "sx"}
        Backend of the compiled interval kernel.

    Returns
    -------
    BeliefModel
    """
    return model_class(mode)(problem, gain=gain, backend=backend)
