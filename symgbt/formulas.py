"""Bounded signal-temporal-logic formulas over regions of the workspace: the formulas, their
parser, their Boolean semantics on sampled signals and their progression one instant at a
time (the language; :mod:`symgbt.stl` is its public face, with the task made of a formula).

A formula is built from *atoms* (a region ``A`` of the workspace: ``A`` means the position is
in ``A``, ``!A`` that it is not), ``&``, ``|``, parentheses and the bounded operators
``F[a,b] φ`` (eventually: at some ``t`` in ``[a, b]``), ``G[a,b] φ`` (always: at every ``t``
in ``[a, b]``) and ``φ U[a,b] ψ`` (until: ``ψ`` at some ``t`` in ``[a, b]`` and ``φ`` at every
instant before it), times in seconds from ``t0 = 0``. ``!`` binds tightest, then ``F``/``G``
(prefix), ``U``, ``&``, ``|``::

    F[5,40] A & G[0,60] !B          reach A between 5 s and 40 s, never enter B
    F[0,30] G[0,5] C                reach C within 30 s and stay there 5 s
    G[0,60] F[0,20] D               come back to D every 20 s
    !S U[0,40] T                    keep out of S until T is reached, within 40 s

Two semantics live here, both on a uniform grid of instants ``t_j = j h``:

* :func:`satisfied` evaluates a formula on Boolean signals of the atoms (``(…, N)`` arrays),
  the discrete-time semantics of a monitor, for Monte Carlo on the rollouts' fine grid;
* :func:`progress` rewrites a formula by one instant given the atoms' values there (formula
  progression): what remains to hold from the next instant on. ``True`` is satisfied,
  ``False`` violated; a planner's node carries the progressed formula (its *progress*).

Where the atoms come from (the chance semantics of a belief) is
:class:`symgbt.tasks.TemporalTask`'s business; this module knows only truth values.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np

from ._docs import shared
from .errors import ArgumentError, ArgumentTypeError
from .geometry import Polytope

__all__ = ["Formula", "Atom", "And", "Or", "Eventually", "Always", "Until", "TRUE", "FALSE",
           "formula", "satisfied", "window_steps", "progress", "atoms", "horizon", "stretched",
           "pending_targets", "STLSyntaxError"]

#: The atom that names the problem's goal when no region is called so.
GOAL = "goal"

#: Times closer than this are equal (windows shift by the grid step at every instant).
_EPS = 1e-9


class STLSyntaxError(ArgumentError):
    """A formula that does not parse: the message names the position and what was expected."""


# --------------------------------------------------------------------------- formulas
class Formula:
    """A formula (immutable, hashable; ``&`` and ``|`` build conjunctions and disjunctions)."""

    def __and__(self, other):
        return conjunction((self, other))

    def __or__(self, other):
        return disjunction((self, other))


@dataclass(frozen=True)
class _Constant(Formula):
    value: bool

    def __str__(self):
        return "true" if self.value else "false"


TRUE, FALSE = _Constant(True), _Constant(False)


@dataclass(frozen=True)
class Atom(Formula):
    """A region by name: the position in it (``inside``) or not.

    Parameters
    ----------
    name : str
        The region's name.
    inside : bool
        In the region (``A``) or out of it (``!A``).
    """

    name: str
    inside: bool = True

    def __invert__(self):
        return Atom(self.name, not self.inside)

    def __str__(self):
        return self.name if self.inside else "!" + self.name


@dataclass(frozen=True)
class _Junction(Formula):
    """Operands joined by :attr:`_join`."""

    args: tuple
    _join = ""

    def __str__(self):
        return "(" + self._join.join(map(str, self.args)) + ")"


def _operator(base, name, doc, **attrs):
    """A subclass of ``base`` named ``name`` with a shared docstring (:mod:`symgbt._docs`)."""
    return shared(type(name, (base,), {"__doc__": doc, "__module__": __name__, **attrs}))


And = _operator(_Junction, "And", "Every one of ``args``.\n\n{operands}\n", _join=" & ")
Or = _operator(_Junction, "Or", "At least one of ``args``.\n\n{operands}\n", _join=" | ")


@dataclass(frozen=True)
class _Windowed(Formula):
    """An operator over one operand and a window ``[a, b]`` (seconds from now)."""

    a: float
    b: float
    arg: Formula
    _op = ""

    def __str__(self):
        return f"{self._op}[{_t(self.a)},{_t(self.b)}] {self.arg}"


Eventually = _operator(_Windowed, "Eventually", "``F[a,b] arg``: ``arg`` at some instant of "
                       "``[a, b]``.\n\n{window}\n", _op="F")
Always = _operator(_Windowed, "Always", "``G[a,b] arg``: ``arg`` at every instant of "
                   "``[a, b]``.\n\n{window}\n", _op="G")


@dataclass(frozen=True)
class Until(Formula):
    """``left U[a,b] right``: ``right`` at some instant ``t`` of ``[a, b]`` and ``left`` at
    every instant before ``t``.

    Parameters
    ----------
    a, b : float
        The window, seconds from now.
    left, right : Formula
        The operands.
    """

    a: float
    b: float
    left: Formula
    right: Formula

    def __str__(self):
        return f"({self.left} U[{_t(self.a)},{_t(self.b)}] {self.right})"


def _t(x):
    return f"{x:g}"


def _window(a, b):
    """A window rounded so that shifted copies compare equal."""
    return round(max(a, 0.0), 9), round(b, 9)


def conjunction(args):
    """``&`` of ``args``, simplified (constants, nesting, duplicates, and of the windows from
    now of one operand the one that implies the others)."""
    return _combine(And, args, TRUE, FALSE)


def disjunction(args):
    """``|`` of ``args``, simplified as :func:`conjunction` (the window implied by the
    others kept)."""
    return _combine(Or, args, FALSE, TRUE)


def _combine(kind, args, unit, zero):
    flat = []
    for f in args:
        if f == zero:
            return zero
        if f == unit:
            continue
        flat.extend(f.args if isinstance(f, kind) else [f])
    # one window per operand of a window starting now: G[0,c]φ ∧ G[0,d]φ = G[0,max]φ,
    # G[0,c]φ ∨ G[0,d]φ = G[0,min]φ, F[0,c]φ ∧ F[0,d]φ = F[0,min]φ, F[0,c]φ ∨ F[0,d]φ =
    # F[0,max]φ (the one implies the other)
    best, out = {}, []
    for f in flat:
        if isinstance(f, Always | Eventually) and f.a == 0.0:
            key = (type(f), f.arg)
            keep_max = (kind is And) == isinstance(f, Always)
            if key in best:
                old = out[best[key]]
                if (f.b > old.b) == keep_max:
                    out[best[key]] = f
                continue
            best[key] = len(out)
        if f not in out:
            out.append(f)
    if not out:
        return unit
    if len(out) == 1:
        return out[0]
    return kind(tuple(sorted(out, key=str)))


# --------------------------------------------------------------------------- parser
_TOKEN = re.compile(r"\s*(?:(?P<op>[FGU])\s*\[\s*(?P<a>[^,\]]*)\s*,\s*(?P<b>[^\]]*)\]"
                    r"|(?P<sym>[!&|()])|(?P<name>[A-Za-z_][A-Za-z0-9_]*)|(?P<bad>\S))")


def _tokens(text):
    pos, out = 0, []
    while pos < len(text):
        m = _TOKEN.match(text, pos)
        if m is None:            # only white space is left
            break
        start = m.start() + len(m.group(0)) - len(m.group(0).lstrip())
        if m.group("bad") is not None:
            if m.group("bad") in "FGU[":
                raise STLSyntaxError(f"task: at position {start}: expected an operator window "
                                     f"like F[a,b]; got {text[start:start + 8]!r}.", "task")
            raise STLSyntaxError(f"task: at position {start}: expected a region name, '!', "
                                 f"'(', an operator F[a,b], G[a,b] or U[a,b]; got "
                                 f"{m.group('bad')!r}.", "task")
        if m.group("op") is not None:
            a, b = (_time(text, m.start("a"), m.group("a")),
                    _time(text, m.start("b"), m.group("b")))
            if not a <= b:
                raise ArgumentError(f"task: at position {start}: the window [{_t(a)},{_t(b)}] "
                                    f"of {m.group('op')} is empty (it must have a <= b).",
                                    "task")
            out.append(("op", m.group("op"), (a, b), start))
        elif m.group("sym") is not None:
            out.append(("sym", m.group("sym"), None, start))
        else:
            out.append(("name", m.group("name"), None, start))
        pos = m.end()
    out.append(("end", None, None, len(text)))
    return out


def _time(text, pos, s):
    try:
        v = float(s)
    except ValueError:
        raise STLSyntaxError(f"task: at position {pos}: expected a time in seconds; got "
                             f"{s.strip()!r}.", "task") from None
    if not math.isfinite(v) or v < 0:
        raise ArgumentError(f"task: at position {pos}: times must be finite and >= 0 (seconds "
                            f"from t0 = 0); got {v!r}.", "task")
    return v


class _Parser:
    def __init__(self, text, names):
        self.text, self.toks, self.i, self.names = text, _tokens(text), 0, names

    def peek(self):
        return self.toks[self.i]

    def take(self):
        t = self.toks[self.i]
        self.i += 1
        return t

    def fail(self, expected):
        kind, val, _, pos = self.peek()
        got = "the end" if kind == "end" else repr(val if kind != "op" else f"{val}[...]")
        raise STLSyntaxError(f"task: at position {pos}: expected {expected}; got {got}.", "task")

    def formula(self):
        f = self.disj()
        if self.peek()[0] != "end":
            self.fail("'&', '|', 'U[a,b]' or the end")
        return f

    def joined(self, symbol, operand, kind):
        """Operands joined by ``symbol`` into one ``kind`` (a single operand alone)."""
        parts = [operand()]
        while self.peek()[:2] == ("sym", symbol):
            self.take()
            parts.append(operand())
        return parts[0] if len(parts) == 1 else kind(tuple(parts))

    def disj(self):
        return self.joined("|", self.conj, Or)

    def conj(self):
        return self.joined("&", self.until, And)

    def until(self):
        left = self.unary()
        while self.peek()[0] == "op" and self.peek()[1] == "U":
            _, _, (a, b), _ = self.take()
            left = Until(a, b, left, self.unary())
        return left

    def unary(self):
        kind, val, win, pos = self.peek()
        if kind == "op" and val in "FG":
            self.take()
            arg = self.unary()
            return (Eventually if val == "F" else Always)(*win, arg)
        if kind == "sym" and val == "!":
            self.take()
            k2, v2, _, p2 = self.peek()
            if k2 != "name":
                raise STLSyntaxError(f"task: at position {p2}: '!' applies to a region name "
                                     f"(negation of a region); got "
                                     f"{'the end' if k2 == 'end' else repr(v2)}.", "task")
            return ~self.atom()
        if kind == "sym" and val == "(":
            self.take()
            f = self.disj()
            if self.peek()[:2] != ("sym", ")"):
                self.fail("')'")
            self.take()
            return f
        if kind == "name":
            return self.atom()
        self.fail("a region name, '!', '(' or an operator F[a,b], G[a,b]")

    def atom(self):
        _, name, _, pos = self.take()
        if name in ("true", "false"):
            return TRUE if name == "true" else FALSE
        if name not in self.names:
            raise ArgumentError(f"task: at position {pos}: {name!r} names no region; the "
                                f"regions are {sorted(self.names)}.", "task")
        return Atom(name)


@shared
def formula(text, regions):
    """The formula of ``text`` over ``regions`` (:class:`Formula`; :func:`symgbt.stl.parse`
    makes the task of it).

    {formula_text}

    Returns
    -------
    Formula

    {formula_errors}
    """
    if not isinstance(text, str):
        raise ArgumentTypeError(f"task must be a formula as text; got {type(text).__name__}.",
                                "task")
    check_regions(regions)
    if not text.strip():
        raise STLSyntaxError("task: at position 0: expected a formula; got an empty text.",
                             "task")
    return _Parser(text, set(regions) | {GOAL}).formula()


def check_regions(regions):
    """Raise a clear error unless ``regions`` maps names to polytopes.

    Parameters
    ----------
    regions : dict of str to Polytope
        The regions.
    """
    if not isinstance(regions, dict) or not regions:
        raise ArgumentTypeError(f"regions must be a non-empty dict of names to Polytopes; got "
                                f"{regions!r}.", "regions")
    for name, r in regions.items():
        if not isinstance(name, str) or not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", name) \
                or name in ("true", "false", "F", "G", "U"):
            raise ArgumentError(f"regions must be named by identifiers other than F, G, U, true "
                                f"and false; got {name!r}.", "regions")
        if not isinstance(r, Polytope):
            raise ArgumentTypeError(f"regions[{name!r}] must be a Polytope; got "
                                    f"{type(r).__name__}.", f"regions[{name!r}]")


# --------------------------------------------------------------------------- structure
@shared
def atoms(formula):
    """Every atom occurrence of ``formula``, in order (an atom that occurs twice twice).

    {formula}

    Returns
    -------
    list of Atom
    """
    if isinstance(formula, Atom):
        return [formula]
    if isinstance(formula, And | Or):
        return [a for f in formula.args for a in atoms(f)]
    if isinstance(formula, Eventually | Always):
        return atoms(formula.arg)
    if isinstance(formula, Until):
        return atoms(formula.left) + atoms(formula.right)
    return []


def stretched(formula, factor):
    """``formula`` with every window's times multiplied by ``factor`` (the same mission
    for a robot ``factor`` times slower).

    Parameters
    ----------
    formula : Formula
        The formula.
    factor : float
        A positive factor.

    Returns
    -------
    Formula
    """
    f = formula
    if isinstance(f, And | Or):
        return type(f)(tuple(stretched(g, factor) for g in f.args))
    if isinstance(f, Eventually | Always):
        return type(f)(*_window(f.a * factor, f.b * factor), stretched(f.arg, factor))
    if isinstance(f, Until):
        return Until(*_window(f.a * factor, f.b * factor), stretched(f.left, factor),
                     stretched(f.right, factor))
    return f


@shared
def horizon(formula):
    """The time up to which ``formula`` reads its signals (seconds).

    {formula}

    Returns
    -------
    float
    """
    if isinstance(formula, And | Or):
        return max((horizon(f) for f in formula.args), default=0.0)
    if isinstance(formula, Eventually | Always):
        return formula.b + horizon(formula.arg)
    if isinstance(formula, Until):
        return formula.b + max(horizon(formula.left), horizon(formula.right))
    return 0.0


# --------------------------------------------------------------------------- semantics
@shared
def satisfied(formula, signals, h):
    """Whether ``formula`` holds at every instant of sampled Boolean signals (discrete-time
    semantics on the grid ``t_j = j h``; a window reads the instants ``j h`` in ``[a, b]``,
    and an instant past the signals' end counts as false, so a formula holds only where the
    signals last long enough to decide it).

    {formula}
    signals : dict of Atom to ndarray of bool, shape (..., N)
        Each positive atom's value at the ``N`` instants (a negated atom is its negation).
    h : float
        The grid step in seconds.

    Returns
    -------
    ndarray of bool, shape (..., N)
        The formula's value from each instant on (index 0: the whole run).
    """
    f = formula
    if isinstance(f, _Constant):
        shape = next(iter(signals.values())).shape
        return np.full(shape, f.value)
    if isinstance(f, Atom):
        s = np.asarray(signals[Atom(f.name)], dtype=bool)
        return s if f.inside else ~s
    if isinstance(f, And | Or):
        vals = [satisfied(g, signals, h) for g in f.args]
        return np.logical_and.reduce(vals) if isinstance(f, And) else \
            np.logical_or.reduce(vals)
    ia, ib = window_steps(f.a, f.b, h)
    if isinstance(f, Eventually | Always):
        s = satisfied(f.arg, signals, h)
        out = np.zeros(s.shape, dtype=bool) if isinstance(f, Eventually) else \
            np.ones(s.shape, dtype=bool)
        for k in range(ia, ib + 1):
            shifted = _shift(s, k)
            out = out | shifted if isinstance(f, Eventually) else out & shifted
        if ib < ia:                       # no instant in the window
            out[...] = isinstance(f, Always)
        return out
    left, right = satisfied(f.left, signals, h), satisfied(f.right, signals, h)
    out = np.zeros(left.shape, dtype=bool)
    before = np.ones(left.shape, dtype=bool)          # left at every instant before k
    for k in range(ib + 1):
        if k >= ia:
            out |= before & _shift(right, k)
        before &= _shift(left, k)
    return out


def window_steps(a, b, h):
    """The first and last instant ``j`` with ``j h`` in ``[a, b]`` (the last below the first
    when the window holds no instant).

    Parameters
    ----------
    a, b : float
        The window, seconds.
    h : float
        The grid step.

    Returns
    -------
    first, last : int
    """
    return int(math.ceil(a / h - _EPS)), int(math.floor(b / h + _EPS))


def _shift(s, k):
    """``s`` read ``k`` instants ahead (false past the end)."""
    if k == 0:
        return s
    out = np.zeros_like(s)
    if k < s.shape[-1]:
        out[..., :-k] = s[..., k:]
    return out


def progress(formula, values, h):
    """What remains of ``formula`` from the next instant on, given the atoms' values now and
    the grid step ``h`` to the next instant (formula progression). Windows shift by ``h``; a
    window that has not opened yet reads no instant now.

    Parameters
    ----------
    formula : Formula
        What must hold from now on.
    values : dict of Atom to bool
        Each atom of the formula now, with its polarity (under chance semantics "in ``A``"
        and "out of ``A``" may both fail).
    h : float
        Seconds to the next instant.

    Returns
    -------
    Formula
        ``TRUE``: satisfied; ``FALSE``: violated.
    """
    f = formula
    if isinstance(f, _Constant):
        return f
    if isinstance(f, Atom):
        return TRUE if values[f] else FALSE
    if isinstance(f, And):
        return conjunction([progress(g, values, h) for g in f.args])
    if isinstance(f, Or):
        return disjunction([progress(g, values, h) for g in f.args])
    now = f.a <= _EPS                    # the window reads this instant
    ends = f.b - h < -_EPS              # ... and no later one
    later = None if ends else _window(f.a - h, f.b - h)
    if isinstance(f, Eventually):
        rest = FALSE if ends else Eventually(*later, f.arg)
        return disjunction([progress(f.arg, values, h), rest]) if now else rest
    if isinstance(f, Always):
        rest = TRUE if ends else Always(*later, f.arg)
        return conjunction([progress(f.arg, values, h), rest]) if now else rest
    rest = FALSE if ends else Until(*later, f.left, f.right)
    keep = conjunction([progress(f.left, values, h), rest])
    return disjunction([progress(f.right, values, h), keep]) if now else keep


def pending_targets(formula):
    """The regions the formula still asks to reach, the soonest deadline first: the positive
    atoms under ``F`` (deadline its window's end) or on the right of ``U``, inside ``G``
    windows from their start (the first obligation ``G[a,b] F[c,d]`` asks for is due at
    ``a + d``), and positive atoms of a ``G`` window (due when it opens).

    Parameters
    ----------
    formula : Formula
        What must still hold.

    Returns
    -------
    list of str
    """
    out = []

    def walk(f, offset, due):
        if isinstance(f, Atom):
            if f.inside:
                out.append((offset if due is None else due, f.name))
        elif isinstance(f, And | Or):
            for g in f.args:
                walk(g, offset, due)
        elif isinstance(f, Eventually):
            walk(f.arg, offset + f.a, offset + f.b if due is None else due)
        elif isinstance(f, Always):
            walk(f.arg, offset + f.a, due)
        elif isinstance(f, Until):
            walk(f.right, offset + f.a, offset + f.b if due is None else due)

    walk(formula, 0.0, None)
    seen, names = set(), []
    for _, name in sorted(out):
        if name not in seen:
            seen.add(name)
            names.append(name)
    return names
