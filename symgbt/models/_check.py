"""What a belief model's interval check says: :class:`CheckResult`, the verdict of one
interval, and :class:`Passage`, what the shared loop over intervals found."""

from __future__ import annotations

import numpy as np

from ..kernels.small import compiled_grid_verdict

__all__ = ["CheckResult", "Passage", "VALID", "NO_GAIN", "grid_verdict"]

#: :meth:`BeliefModel._check`'s verdict for a valid interval (else a constraint's index).
VALID = -1
#: Its verdict where no stabilising feedback gain exists on the interval.
NO_GAIN = -2


class CheckResult:
    """The verdict of one interval check (:meth:`BeliefModel.check`).

    Parameters
    ----------
    reason : {"valid", "constraint", "no_gain"}
        Valid; a constraint violated; no stabilising feedback gain exists on the interval.
    index : int
        The violated constraint's index (``reason="constraint"``), else -1.
    name, kind : str or None
        The violated constraint's name and kind; ``kind="no_gain"`` for that reason.
    mean, Sigma, Lambda : ndarray or None
        The belief after the update at the interval's end, owned by the result (copies),
        when the interval is valid (or when asked with ``keep_end``); None otherwise.
    """

    __slots__ = ("reason", "index", "name", "kind", "mean", "Sigma", "Lambda")

    def __init__(self, reason, index=-1, name=None, kind=None, mean=None, Sigma=None,
                 Lambda=None):
        self.reason, self.index, self.name, self.kind = reason, index, name, kind
        self.mean, self.Sigma, self.Lambda = mean, Sigma, Lambda

    @property
    def valid(self):
        """Whether every constraint holds over the interval."""
        return self.reason == "valid"

    @property
    def end(self):
        """``(mean, Sigma, Lambda)`` after the update (None when invalid)."""
        return None if self.mean is None else (self.mean, self.Sigma, self.Lambda)

    def __repr__(self):
        if self.valid:
            return "CheckResult(valid)"
        if self.reason == "constraint":
            return f"CheckResult(violates {self.index}: {self.name})"
        return f"CheckResult({self.reason})"


class Passage:
    """What :meth:`BeliefModel.follow` found along a sequence of intervals.

    Parameters
    ----------
    beliefs : list of tuple
        ``(mean, Sigma, Lambda)`` at the start of the first interval and after every valid
        one (``done + 1`` entries for ``done`` valid intervals).
    failure : CheckResult or None
        The check of the first invalid interval.
    progress : object
        The task's progress after the last valid interval (None without a task).
    reached : bool
        Whether the task accepted at the end of the last valid interval (the passage stops
        there).
    """

    __slots__ = ("beliefs", "failure", "progress", "reached")

    def __init__(self, beliefs, failure, progress, reached):
        self.beliefs, self.failure = beliefs, failure
        self.progress, self.reached = progress, reached

    @property
    def done(self):
        """Valid intervals followed."""
        return len(self.beliefs) - 1

    @property
    def end(self):
        """The belief after the last valid interval (the start when none is)."""
        return self.beliefs[-1]


def grid_verdict(h, cond, cap, risk, barrier, p_safe):
    """The verdict of a check on a dense grid: ``-1`` when every grid point holds, else the
    index of the violated constraint at the first grid point that fails.

    Parameters
    ----------
    h, cond : ndarray, shape (N, M)
        Barrier values and barrier conditions at the grid points.
    cap : ndarray or None, shape (N, M)
        Capacities (tight risk), else None.
    risk : ndarray or None, shape (N,)
        Risk needed per grid point (tight risk), else None.
    barrier : bool
        Whether the barrier condition is checked.
    p_safe : float
        The risk bound.

    Returns
    -------
    int
    """
    if risk is None and (fast := compiled_grid_verdict()) is not None:
        return fast(h, cond, barrier)                 # the same, in C
    if risk is not None:
        if risk.max() <= p_safe:
            return -1
        i = int(np.argmax(risk > p_safe))
        return int(np.argmin(cap[i]))
    if barrier:
        if h.min() >= 0.0 and cond.min() >= 0.0:
            return -1
        bad = (h < 0.0) | (cond < 0.0)
    else:
        if h.min() >= 0.0:
            return -1
        bad = h < 0.0
    # the first grid point that fails, its first constraint: the first True in C order
    return int(np.argmax(bad)) % bad.shape[1]
