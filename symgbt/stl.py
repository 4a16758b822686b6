"""Temporal-logic tasks, the public face: :func:`parse` makes the task of a formula over
regions (:class:`symgbt.TemporalTask`, what ``problem.replace(task=)`` takes), and the formula
language of :mod:`symgbt.formulas` (formulas, parser, monitor, progression) is here too."""

from __future__ import annotations

from ._docs import shared
from .formulas import (  # noqa: F401 - the language, here too (documented in formulas)
    FALSE,
    GOAL,
    TRUE,
    Always,
    And,
    Atom,
    Eventually,
    Formula,
    Or,
    STLSyntaxError,
    Until,
    atoms,
    check_regions,
    formula,
    horizon,
    pending_targets,
    progress,
    satisfied,
    stretched,
)
from .tasks import TemporalTask

__all__ = ["parse"]


@shared
def parse(text, regions):
    """The temporal-logic task of ``text`` over ``regions``: what ``problem.replace(task=)``
    takes (:class:`symgbt.TemporalTask`; :func:`formula` is the formula alone). An atom
    ``goal`` that no region names is the problem's goal.

    {formula_text}

    Returns
    -------
    TemporalTask

    {formula_errors}
    """
    return TemporalTask(text, regions)
