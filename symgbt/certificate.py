"""Certificates: a proof that a plan keeps its chance constraints at every instant.

:func:`certify` bounds every constraint's barrier value ``h_j = αᵀx̄ − γ − c(δ_j)σ`` from
below over every sub-interval of every measurement interval of a plan, with the bounds of
:func:`symgbt.kernels.certified_reference` (the proof is in docs/concepts, "The certified
check"). Where every bound is non-negative (``risk="tight"``: where the bound of the total
needed risk stays at most ``P_safe``), no instant of the plan, between grid points or not,
has a constraint above its risk: the plan is certified. Where a bound is negative the
certificate names the first interval, constraint and sub-interval, and samples the exact
``h`` there to say whether the constraint really fails or the bound is too coarse (then a
finer ``substeps`` may certify it).

The certificate is of the plan's own belief model: a continuous-time plan under the
continuously predicted feedback, a discrete-time plan under its feedback held between
measurements, so a DT plan checked at measurement times only can be certified (or shown to
fail) between them. Both sides of every measurement are covered: the update leaves the total
covariance ``Γ = Σ + Λ`` and the mean unchanged, and the updated belief is the start of the
next interval, whose first sub-interval includes it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import models
from ._validation import as_positive
from .barriers import capacity, quantile_risk
from .plan import Plan

__all__ = ["Certificate", "Failure", "certify"]

#: Samples per sub-interval where a failure's exact ``h`` is looked for.
FAILURE_SAMPLES = 64


@dataclass(frozen=True)
class Failure:
    """Where a certificate first fails.

    Attributes
    ----------
    interval : int
        The measurement interval.
    constraint : int
        The constraint with the lowest bound there.
    name, kind : str
        Its name and kind.
    start, end : float
        The sub-interval (times from the plan's start).
    time : float
        The instant of the sub-interval where the exact ``h`` is lowest (of
        :data:`FAILURE_SAMPLES` samples).
    bound : float
        The certified lower bound of ``h`` on the sub-interval (``risk="tight"``: of the
        total needed risk, an upper bound, above ``P_safe``).
    exact : float
        The lowest exact ``h`` sampled on the sub-interval (``risk="tight"``: the largest
        exact total risk).
    real : bool
        Whether the exact value confirms the failure (``h < 0``, or a total risk above
        ``P_safe``); if not, the bound is too coarse to prove the sub-interval.
    """

    interval: int
    constraint: int
    name: str
    kind: str
    start: float
    end: float
    time: float
    bound: float
    exact: float
    real: bool


@dataclass(frozen=True)
class Certificate:
    """The result of :func:`certify`; :attr:`valid` says whether the plan is certified, i.e.
    every instant keeps every chance constraint.

    Attributes
    ----------
    lower : ndarray, shape (k, M)
        Per interval and constraint, a certified lower bound of ``min_t h_j(t)``, in the units
        of ``h`` (unit normals in workspace units for state constraints, in control units for
        control faces; ``c(δ_j)`` of the problem's uniform allocation).
    bounds : ndarray, shape (k, m, M)
        The bounds per sub-interval (``lower`` is their minimum).
    risk : ndarray or None, shape (k, m)
        ``risk="tight"``: an upper bound of the total needed risk per sub-interval; the
        certificate is valid when it stays at most ``p_safe``.
    times : ndarray, shape (k m + 1,)
        The sub-interval boundaries.
    sampled_times : ndarray, shape (k s + 1,)
        Instants where ``h`` was evaluated exactly (``s = 4m`` per interval).
    sampled_h : ndarray, shape (k s + 1, M)
        The exact ``h_j`` there (each instant with its own separating half-space).
    failure : Failure or None
        Where the certificate first fails.
    names, kinds : tuple of str
        The constraints' names and kinds.
    mode : str
        The plan's belief model.
    substeps : int
        Sub-intervals ``m`` per measurement interval.
    allocation : {"uniform", "tight"}
        The problem's risk allocation.
    p_safe : float
        The problem's risk bound.
    """

    lower: np.ndarray
    bounds: np.ndarray
    risk: np.ndarray | None
    times: np.ndarray
    sampled_times: np.ndarray
    sampled_h: np.ndarray
    failure: Failure | None
    names: tuple
    kinds: tuple
    mode: str
    substeps: int
    allocation: str
    p_safe: float

    @property
    def valid(self):
        """Whether the plan is certified (no :attr:`failure`)."""
        return self.failure is None

    @property
    def margin(self):
        """The smallest certified lower bound (``inf`` for a plan of no interval)."""
        return float(self.lower.min()) if self.lower.size else float("inf")

    def summary(self):
        """A few lines saying what was proven, or where and why the proof fails.

        Returns
        -------
        str
        """
        k = self.lower.shape[0]
        head = (f"{self.mode.upper()} plan, {k} intervals of {self.substeps} sub-intervals, "
                f"{len(self.names)} constraints, {self.allocation} allocation, "
                f"P_safe {self.p_safe:g}: ")
        if self.valid:
            what = (f"the total needed risk stays at most {self.risk.max():.3g}"
                    if self.risk is not None and self.risk.size else
                    f"every h stays at least {self.margin:.4g}")
            return head + f"CERTIFIED ({what} at every instant)."
        f = self.failure
        val = "risk bound" if self.risk is not None else "h bound"
        verdict = ("the exact value confirms it: the plan breaks its chance constraint there"
                   if f.real else "the exact value does not: the bound is too coarse there "
                   "(a finer substeps may prove it)")
        return (head + f"NOT CERTIFIED: interval {f.interval}, constraint {f.constraint} "
                f"({f.name}), sub-interval [{f.start:.4g}, {f.end:.4g}] s: {val} "
                f"{f.bound:.4g}, exact {f.exact:.4g} at t = {f.time:.4g} s; {verdict}.")

    def plot(self, ax=None):
        """Draw the bounds against time (:func:`symgbt.plotting.plot_certificate`).

        Parameters
        ----------
        ax : matplotlib Axes or sequence of two, optional

        Returns
        -------
        list of matplotlib artists
        """
        from .plotting import plot_certificate

        return plot_certificate(self, ax=ax)

    def to_dict(self):
        """Plain data (JSON-ready).

        Returns
        -------
        dict
        """
        f = self.failure
        return {
            "valid": self.valid, "mode": self.mode, "substeps": self.substeps,
            "allocation": self.allocation, "p_safe": self.p_safe, "margin": self.margin,
            "names": list(self.names), "kinds": list(self.kinds),
            "lower": self.lower.tolist(),
            "risk": None if self.risk is None else self.risk.max(axis=1).tolist(),
            "failure": None if f is None else {
                "interval": f.interval, "constraint": f.constraint, "name": f.name,
                "kind": f.kind, "start": f.start, "end": f.end, "time": f.time,
                "bound": f.bound, "exact": f.exact, "real": f.real},
        }

    def __repr__(self):
        return (f"Certificate(valid={self.valid}, mode={self.mode!r}, "
                f"intervals={self.lower.shape[0]}, margin={self.margin:.4g})")


def certify(problem, plan, substeps=None):
    """Prove that ``plan`` keeps every chance constraint of ``problem`` at every instant.

    Parameters
    ----------
    problem : Problem
        The problem (its constraints, allocation and noise).
    plan : Plan
        The plan, of any certifiable belief model (``"ct"`` or ``"dt"``), fresh or loaded.
    substeps : int, optional
        Sub-intervals ``m`` per measurement interval; the plan's by default. More sub-intervals
        give tighter bounds.

    Returns
    -------
    Certificate

    Raises
    ------
    ArgumentError
        When the plan is of another system or start, or of a belief model that cannot be
        certified.
    """
    Plan.judged_on(plan, problem, "the certificate is for this problem")
    m = plan.substeps if substeps is None else as_positive("substeps", substeps, integer=True)
    cls = models.model_class(plan.mode, plan.system)
    settings = cls.certificate_settings(plan.settings_for(problem))   # refuses, with why
    # one model per gain of the plan (the certified check takes one gain)
    gains, index = plan.gain_choices()
    coarse_s = settings.replace(substeps=m, gains=None)
    fine_s = settings.replace(substeps=4 * m, gains=None)
    coarse_g = [models.model(problem, plan.mode, gain=K, settings=coarse_s) for K in gains]
    fine_g = [models.model(problem, plan.mode, gain=K, settings=fine_s) for K in gains]
    fine = fine_g[0]
    tight = settings.risk == "tight"
    cons, c = problem.constraints, problem.quantiles
    dt, k, M = plan.system.dt, plan.n_intervals, cons.n_constraints

    b = problem.start
    x, S, L = b.mean, b.Sigma, b.Lambda
    bounds, risk, sampled, starts = [], [], [], []
    for u, g in zip(plan.controls, index):
        coarse = coarse_g[g]
        out = coarse.certify_interval(x, S, L, u)
        bounds.append(out.lower)
        risk.append(out.risk)
        sampled.append(_exact_h(fine_g[g], cons, c, x, S, L, u))
        starts.append((x, S, L))
        x, S, L = coarse.end_belief(x, S, L, u)
    bounds = np.array(bounds).reshape(k, m, M)
    risk = np.array(risk).reshape(k, m) if tight else None
    lower = bounds.min(axis=1) if k else np.zeros((0, M))
    times = np.arange(k * m + 1) * (dt / m)
    ftaus = fine.certification_flow().tables.taus
    sampled_times = np.concatenate([i * dt + ftaus[:-1] for i in range(k)] + [[k * dt]])
    if k:
        sampled_h = np.concatenate([h[:-1] for h in sampled] + [sampled[-1][-1:]])
    else:                                       # the start alone
        sampled_h = _exact_h(fine, cons, c, x, S, L, np.zeros(plan.system.n_controls))[:1]

    failure = None
    bad = (risk > problem.constraint_budget) if tight else (bounds < 0.0).any(axis=2)
    if bad.any():
        # the first failing interval; there the constraint and sub-interval of the lowest
        # bound (tight: the sub-interval of the largest risk bound)
        i = int(np.argwhere(bad)[0, 0])
        if tight:
            s = int(np.argmax(risk[i]))
            j = int(np.argmin(bounds[i, s]))
        else:
            j = int(np.argmin(lower[i]))
            s = int(np.argmin(bounds[i, :, j]))
        x, S, L = starts[i]
        failure = _failure(coarse_g[index[i]], cons, c, problem, i, s, j, m, dt, x, S, L,
                           plan.controls[i],
                           bounds, risk, tight)
    return Certificate(lower, bounds, risk, times, sampled_times, sampled_h, failure,
                       tuple(problem.constraint_names), tuple(cons.kinds), plan.mode, m,
                       settings.risk, float(problem.constraint_budget))


def _exact_terms(model, cons, mean, Sigma, Lambda, u):
    """The exact margins and spreads of every constraint on the grid of ``model``'s
    certification flow over one interval (each instant with its own separating half-space)."""
    flow = model.certification_flow()
    X, S, Lt = flow.belief(mean, Sigma, Lambda, u)
    G, Lc = flow.spreads(S, Lt)
    ms, ss, _, _ = cons.state_terms(X, np.zeros_like(X), G, np.zeros_like(G))
    mu, su, _, _ = cons.control_terms(u, np.eye(len(u)), Lc, np.zeros_like(Lc))
    return np.concatenate([ms, mu], axis=1), np.concatenate([ss, su], axis=1)


def _exact_h(model, cons, c, mean, Sigma, Lambda, u):
    """``h_j = margin − c_j σ`` of :func:`_exact_terms`."""
    margin, sigma = _exact_terms(model, cons, mean, Sigma, Lambda, u)
    return margin - c * sigma


def _failure(model, cons, c, problem, i, s, j, m, dt, mean, Sigma, Lambda, u, bounds, risk,
             tight):
    """The :class:`Failure` of sub-interval ``s`` of interval ``i``, constraint ``j``, with
    the exact values sampled on the sub-interval."""
    sub = models.model(problem, model.mode, gain=model.gain,
                       settings=model.settings.replace(substeps=m * FAILURE_SAMPLES))
    margin, sigma = _exact_terms(sub, cons, mean, Sigma, Lambda, u)
    seg = slice(s * FAILURE_SAMPLES, (s + 1) * FAILURE_SAMPLES + 1)
    taus = sub.certification_flow().tables.taus[seg]
    if tight:
        total = quantile_risk(capacity(margin[seg], sigma[seg], 0.0, 0.0, 1.0,
                                       check="dense")).sum(axis=1)
        w = int(np.argmax(total))
        value, bound = float(total[w]), float(risk[i, s])
        real = value > problem.constraint_budget
    else:
        h = margin[seg, j] - c[j] * sigma[seg, j]
        w = int(np.argmin(h))
        value, bound = float(h[w]), float(bounds[i, s, j])
        real = value < 0.0
    step = dt / m
    return Failure(int(i), j, problem.constraint_names[j], cons.kinds[j], i * dt + s * step,
                   i * dt + (s + 1) * step, float(i * dt + taus[w]), bound, value, real)
