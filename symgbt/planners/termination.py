"""Composable stop conditions for the planners.

A condition is called with the :class:`SearchState` of the running search and returns True
to stop. Conditions compose: ``TimeLimit(30) | FirstSolution()`` stops at whichever comes
first, ``IterationLimit(1000) & CostReached(60.0)`` when both hold.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .._validation import as_positive

__all__ = [
    "SearchState",
    "StopCondition",
    "TimeLimit",
    "IterationLimit",
    "FirstSolution",
    "CostReached",
    "AnyOf",
    "AllOf",
]


@dataclass
class SearchState:
    """What a stop condition and a progress callback see.

    Attributes
    ----------
    iteration : int
        Iterations done.
    nodes : int
        Nodes in the tree.
    best_cost : float
        Cost of the best solution so far (``inf`` before the first).
    elapsed : float
        Seconds since the search started.
    """

    iteration: int = 0
    nodes: int = 0
    best_cost: float = math.inf
    elapsed: float = 0.0

    @property
    def solved(self):
        """Whether a solution has been found."""
        return self.best_cost < math.inf


class StopCondition:
    """Base class: ``cond(state) -> bool``; combine with ``|`` (any) and ``&`` (all)."""

    def __call__(self, state):
        raise NotImplementedError

    def __or__(self, other):
        return AnyOf(self, other)

    def __and__(self, other):
        return AllOf(self, other)


class TimeLimit(StopCondition):
    """Stop after ``seconds`` of wall-clock time.

    Parameters
    ----------
    seconds : float
        Budget, > 0.
    """

    def __init__(self, seconds):
        self.seconds = as_positive("seconds", seconds)

    def __call__(self, state):
        return state.elapsed >= self.seconds

    def __repr__(self):
        return f"TimeLimit({self.seconds:g})"


class IterationLimit(StopCondition):
    """Stop after ``iterations`` iterations.

    Parameters
    ----------
    iterations : int
        Budget, >= 1.
    """

    def __init__(self, iterations):
        self.iterations = as_positive("iterations", iterations, integer=True)

    def __call__(self, state):
        return state.iteration >= self.iterations

    def __repr__(self):
        return f"IterationLimit({self.iterations})"


class FirstSolution(StopCondition):
    """Stop as soon as a solution exists."""

    def __call__(self, state):
        return state.best_cost < math.inf

    def __repr__(self):
        return "FirstSolution()"


class CostReached(StopCondition):
    """Stop once the best cost is at most ``cost``.

    Parameters
    ----------
    cost : float
        Target cost.
    """

    def __init__(self, cost):
        self.cost = float(cost)

    def __call__(self, state):
        return state.best_cost <= self.cost

    def __repr__(self):
        return f"CostReached({self.cost:g})"


class _Combination(StopCondition):
    """Conditions combined by :attr:`_reduce` (nested combinations of the same kind are
    flattened)."""

    _reduce = staticmethod(any)
    _join = " | "

    def __init__(self, *conditions):
        self.conditions = _flatten(type(self), conditions)

    def __call__(self, state):
        return self._reduce(c(state) for c in self.conditions)

    def __repr__(self):
        return self._join.join(map(repr, self.conditions))


class AnyOf(_Combination):
    """Stop when any of the conditions holds.

    Parameters
    ----------
    *conditions : StopCondition
        The conditions.
    """


class AllOf(_Combination):
    """Stop when all of the conditions hold.

    Parameters
    ----------
    *conditions : StopCondition
        The conditions.
    """

    _reduce = staticmethod(all)
    _join = " & "

    def __repr__(self):
        return "(" + super().__repr__() + ")"


def _flatten(kind, conditions):
    out = []
    for c in conditions:
        if not callable(c):
            raise TypeError(f"conditions must be StopConditions or callables; got {c!r}.")
        out.extend(c.conditions if isinstance(c, kind) else [c])
    if not out:
        raise ValueError("conditions must hold at least one condition; got none.")
    return out
