"""How a problem is checked, apart from what it asks.

A :class:`~symgbt.Problem` holds the question (system, start, world, goal or task,
``P_safe``); a :class:`CheckSettings` holds how intervals are checked: the grid's sub-steps,
the risk allocation, the kind of check, the barrier rate and the choice of feedback gains.
Planners, certificates and refinement build belief models with other settings
(``models.model(problem, mode, settings=...)``) without copying the problem.
"""

from __future__ import annotations

import dataclasses
import numbers

import numpy as np

from ._validation import as_choice, as_list, as_positive, check_names
from .barriers import CHECKS, RISKS
from .errors import ArgumentError, ArgumentTypeError

__all__ = ["CheckSettings", "SETTING_NAMES"]


@dataclasses.dataclass(frozen=True, eq=False)
class CheckSettings:
    """How a belief model checks its intervals.

    Parameters
    ----------
    substeps : int
        Grid sub-steps ``m`` per measurement interval for the continuous-time check.
    risk : {"uniform", "tight"}
        Risk allocation: ``P_safe / M`` per constraint (the paper) or exactly the risk each
        constraint needs, summed and compared with ``P_safe``.
    check : {"barrier", "dense", "certified"}
        ``"barrier"`` checks ``h ≥ 0`` and ``ḣ + λh ≥ 0`` at every grid point (the paper);
        ``"dense"`` checks ``h ≥ 0`` only; ``"certified"`` proves ``h ≥ 0`` at every instant
        of every sub-interval. The discrete-time baseline always checks the measurement
        times.
    barrier_rate : float, optional
        ``λ`` of the barrier condition ``ḣ + λh ≥ 0``; None (default) means ``1/δt = m/Δt``,
        which follows ``substeps`` (:meth:`rate`).
    gains : sequence, optional
        Feedback gains the planners choose from, one per edge: positive numbers ``ρ`` (the
        LQR gain with weights ``Q = I``, ``R = ρ I``) or ``(m, n)`` matrices (gains of the
        continuous-time controller). None: one gain, the problem's ``gain``. Validated
        against the system by :class:`~symgbt.Problem` and the models.
    """

    substeps: int = 10
    risk: str = "uniform"
    check: str = "barrier"
    barrier_rate: float | None = None
    gains: tuple | None = None

    def __post_init__(self):
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731
        set_("substeps", as_positive("substeps", self.substeps, integer=True))
        set_("risk", as_choice("risk", self.risk, RISKS))
        set_("check", as_choice("check", self.check, CHECKS))
        if self.barrier_rate is not None:
            set_("barrier_rate", as_positive("barrier_rate", self.barrier_rate))
        if self.gains is not None:
            set_("gains", _gain_items(self.gains))

    def rate(self, dt):
        """The barrier rate ``λ`` for a measurement interval ``dt``.

        Parameters
        ----------
        dt : float
            ``Δt``.

        Returns
        -------
        float
        """
        return self.substeps / dt if self.barrier_rate is None else float(self.barrier_rate)

    def replace(self, **changes):
        """A copy with some settings changed.

        Parameters
        ----------
        **changes
            Settings by name (``substeps=40``, ``check="certified"``, ...).

        Returns
        -------
        CheckSettings
        """
        check_names("replace() got unknown settings", changes, SETTING_NAMES)
        return dataclasses.replace(self, **changes)

    def to_dict(self):
        """The settings as plain data (gain matrices as nested lists).

        Returns
        -------
        dict
        """
        gains = None if self.gains is None else [
            g if np.ndim(g) == 0 else np.asarray(g).tolist() for g in self.gains]
        return {"substeps": self.substeps, "risk": self.risk, "check": self.check,
                "barrier_rate": self.barrier_rate, "gains": gains}

    @classmethod
    def from_dict(cls, data):
        """The settings of :meth:`to_dict`.

        Parameters
        ----------
        data : dict
            Settings by name (missing ones take their defaults).

        Returns
        -------
        CheckSettings
        """
        check_names("settings got unknown names", data, SETTING_NAMES)
        data = dict(data)
        if data.get("gains") is not None:
            data["gains"] = [g if np.ndim(g) == 0 else np.array(g, dtype=float)
                             for g in data["gains"]]
        return cls(**data)

    def __eq__(self, other):
        if not isinstance(other, CheckSettings):
            return NotImplemented
        return self.to_dict() == other.to_dict()

    __hash__ = None

    def __repr__(self):
        parts = [f"{f.name}={getattr(self, f.name)!r}" for f in dataclasses.fields(self)
                 if f.name != "gains" and getattr(self, f.name) != f.default]
        if self.gains is not None:
            parts.append(f"gains=<{len(self.gains)} choices>")
        return f"CheckSettings({', '.join(parts)})"


#: The names of the check settings.
SETTING_NAMES = tuple(f.name for f in dataclasses.fields(CheckSettings))


def _gain_items(gains):
    """The gain choices as a tuple of floats (LQR weights) and float arrays (shapes are
    checked against the system by the problem)."""
    if isinstance(gains, str) or (isinstance(gains, np.ndarray) and gains.ndim != 3):
        raise ArgumentTypeError(f"gains must be a sequence of LQR weights or gain matrices; "
                                f"got {type(gains).__name__}.", "gains")
    items = as_list("gains", gains, "LQR weights or gain matrices")
    if not items:
        raise ArgumentError("gains must hold at least one gain; got an empty sequence.",
                            "gains")
    out = []
    for i, g in enumerate(items):
        if np.ndim(g) == 0:
            if isinstance(g, bool) or not isinstance(g, numbers.Real):
                raise ArgumentTypeError(f"gains[{i}] must be a positive number or a gain "
                                        f"matrix; got {type(g).__name__}.", f"gains[{i}]")
            out.append(as_positive(f"gains[{i}]", g))
        else:
            out.append(g)
    return tuple(out)
