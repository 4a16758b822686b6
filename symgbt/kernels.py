"""The compiled interval kernel and its numpy reference.

For one measurement interval, from the belief ``(x̄, Σ, Λ)`` at its start and the nominal
control ``ǔ``, the kernel returns at every grid point ``τ_j = j Δt / m`` (``j = 0..m``, the
first with the belief after the previous update, the last with the belief before the next)
the barrier value ``h`` and the barrier condition ``ḣ + λh`` of every constraint, and the
belief after the Kalman update at the interval's end.

The constraints and their order are those of :class:`symgbt.constraints.Constraints`:
obstacle boxes through the separating half-space at the Euclidean closest point of the box
to the mean position (recomputed at every grid point; the face of largest margin when the
mean is inside), general polytope obstacles through their face of largest margin, state
half-spaces used directly, control faces.

The kernel is CasADi SX in compact form: one per-grid-point function, mapped over the grid
(the generated C is a loop over the grid calling it), and the end-of-interval jump, in one
function. Flow tables, gain, system matrices and constraint data are inputs, so ``Δt``,
``K``, noise levels, obstacle positions and risks change without a recompile; only the
structure is compiled in: dimensions, sparsity patterns, the number of constraints of each
kind, the outputs, and the grid size ``m + 1``. (The grid size could be left to a run-time
``Function.map`` over the compiled point kernel, but that costs about 0.3 µs per grid point
in call overhead, doubling the interval time; a new ``m`` costs one compile instead.)
The function is generated as C, compiled with the machine's C compiler (``$CC``, else
``gcc``; flags ``$SYMGBT_CFLAGS``, default ``-O2``), cached on disk (``$SYMGBT_CACHE_DIR``
or the user cache directory, never the working directory) and called through
``Function.buffer()`` on preallocated arrays. Without a compiler the same function runs on
CasADi's virtual machines through the same buffer API, with one warning.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import subprocess
import tempfile
import warnings
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from . import _cache
from ._validation import as_choice, as_positive, as_vector
from ._version import __version__
from .barriers import (
    BIG,
    CHECKS,
    RISKS,
    barrier_functions,
    capacity,
    certified_bounds,
    quantile_risk,
    required_risk,
)
from .constraints import Constraints
from .dynamics import (
    INTERNAL_STEPS,
    SYSTEM_NOISE,
    BeliefDynamics,
    DiscreteBeliefDynamics,
    FlowTables,
    belief_rhs,
    kalman_jump,
    kalman_update,
    linearised_step,
)
from .errors import ArgumentError, ArgumentTypeError, KernelCompileError

__all__ = [
    "IntervalKernel",
    "IntervalOutput",
    "LinearisedKernel",
    "compiled_function",
    "bind_buffers",
    "interval_reference",
    "cache_dir",
]

log = logging.getLogger("symgbt")

# The generated expression is written by these modules: their text is part of every kernel's
# signature, so that no library built from other code is ever loaded.
_KERNEL_SOURCES = hashlib.sha256(b"".join(
    (Path(__file__).parent / nm).read_bytes() for nm in ("kernels.py", "barriers.py",
                                                         "dynamics.py", "constraints.py")
)).hexdigest()[:16]
_WARNED_NO_CC = False


# --------------------------------------------------------------------------- outputs
@dataclass
class IntervalOutput:
    """What one interval evaluation returns (arrays of shape (m + 1, M) unless noted).

    Attributes
    ----------
    h : ndarray
        Barrier values; with ``check="certified"``, shape (m, M): the certified lower bound
        of ``h`` over each sub-interval.
    condition : ndarray or None
        ``ḣ + λh`` (None with ``check="certified"``).
    capacity : ndarray or None
        Largest quantile each constraint allows (``risk="tight"`` only).
    risk : ndarray or None, shape (m + 1,)
        ``Σ_j Φ(−capacity_j)`` per grid point (``risk="tight"`` only).
    mean, Sigma, Lambda : ndarray
        The belief after the update at the interval's end.
    """

    h: np.ndarray
    condition: np.ndarray | None
    capacity: np.ndarray | None
    risk: np.ndarray | None
    mean: np.ndarray
    Sigma: np.ndarray
    Lambda: np.ndarray

    def copy(self):
        """A copy that later kernel calls do not overwrite."""
        c = lambda a: None if a is None else np.array(a)  # noqa: E731
        return IntervalOutput(*(c(getattr(self, k)) for k in self.__dataclass_fields__))


# --------------------------------------------------------------------------- cache
def cache_dir():
    """Directory compiled kernels are written to: ``$SYMGBT_CACHE_DIR`` or the user cache
    directory (a private temporary one, with a warning, when that cannot be written).

    Returns
    -------
    Path
    """
    return _cache.cache_dir()


def _cflags():
    return os.environ.get("SYMGBT_CFLAGS", "-O2").split()


def _find_compiler():
    cc = os.environ.get("CC", "gcc")
    return shutil.which(cc) or (shutil.which("cc") if "CC" not in os.environ else None)


# --------------------------------------------------------------------------- structure
def _pattern(M):
    """Structural non-zeros of a matrix, or of a stack of matrices (union over the stack)."""
    nz = np.abs(np.asarray(M)) > 0
    return np.any(nz, axis=tuple(range(nz.ndim - 2))) if nz.ndim > 2 else nz


def _sparsity(mask):
    rows, cols = np.nonzero(mask)
    return ca.Sparsity.triplet(mask.shape[0], mask.shape[1], rows.tolist(), cols.tolist())


def _unpack_check(M, sp, N, shared):
    """The entries of ``M`` (one matrix, or a stack of ``N``) outside the pattern ``sp``."""
    mask = np.zeros((sp.size1(), sp.size2()), dtype=bool)
    r, c = sp.get_triplet()
    mask[r, c] = True
    M = np.asarray(M, float)
    return (M if shared else M.reshape(N, *mask.shape))[..., ~mask]


def _pack(M, sp):
    """Non-zeros of ``M`` in CasADi's (column-major) order for sparsity ``sp``."""
    return np.ascontiguousarray(np.asarray(M, float).ravel(order="F")[sp.find()])


class _Layout:
    """Names, sparsity patterns and values of the kernel's inputs."""

    def __init__(self):
        self.names, self.sparsity, self.shared = [], [], []

    def add(self, name, mask, shared=True):
        self.names.append(name)
        self.sparsity.append(_sparsity(mask))
        self.shared.append(shared)


def _constraint_layout(lay, cons, n, m):
    """The constraint inputs of a kernel (the same for every belief model)."""
    dense = lambda r, c: np.ones((r, c), dtype=bool)  # noqa: E731
    d = len(cons.position)
    lay.add("box_lo", dense(d, cons.n_boxes))
    lay.add("box_hi", dense(d, cons.n_boxes))
    for i, (H, _) in enumerate(cons.polytopes):
        lay.add(f"poly_H{i}", dense(d, H.shape[0]))
        lay.add(f"poly_g{i}", dense(H.shape[0], 1))
    lay.add("alpha", _pattern(cons.alpha.T) if cons.alpha.size else np.zeros((n, 0), bool))
    lay.add("gamma", dense(cons.alpha.shape[0], 1))
    lay.add("beta", _pattern(cons.beta.T) if cons.beta.size else np.zeros((m, 0), bool))
    lay.add("eta", dense(cons.beta.shape[0], 1))
    lay.add("c", dense(cons.n_constraints, 1))
    lay.add("lam", dense(1, 1))


def _build_layout(dyn, cons, tables, check="barrier", gain_set=None):
    s = dyn.system
    n, m, p = s.n_states, s.n_controls, s.n_outputs
    lay = _Layout()
    dense = lambda r, c: np.ones((r, c), dtype=bool)  # noqa: E731
    lay.add("x0", dense(n, 1))
    lay.add("S0", dense(n, n))
    lay.add("L0", dense(n, n))
    lay.add("u", dense(m, 1))
    lay.add("A", _pattern(s.A))
    lay.add("B", _pattern(s.B))
    lay.add("D", _pattern(s.process_noise))
    # with a gain set, the union of the gains' patterns (and of their closed-loop tables)
    Ks = [dyn.K] + [K for K, _ in gain_set or ()]
    Pcls = [tables.Phi_cl] + [T for _, T in gain_set or ()]
    lay.add("K", _pattern(np.array(Ks)))
    lay.add("C", _pattern(s.C))
    lay.add("R", dense(p, p))          # dense: a sensing region's R may fill it
    lay.add("meas", dense(1, 1))       # 1: the Kalman update at the end, 0: none
    eye = np.eye(n, dtype=bool)
    lay.add("Phi", _pattern(tables.Phi) | eye, shared=False)
    lay.add("Psi", _pattern(tables.Psi), shared=False)
    lay.add("W", _pattern(tables.W), shared=False)
    lay.add("Phi_cl", _pattern(np.concatenate(Pcls)) | eye, shared=False)
    _constraint_layout(lay, cons, n, m)
    if check == "certified":
        lay.add("kap", dense(2, 1))
        lay.add("grow", dense(2, tables.taus.shape[0] - 1))
    return lay


def _signature(dyn, cons, layout, risk, check, N):
    spec = {
        "version": __version__,
        "sources": _KERNEL_SOURCES,
        "casadi": ca.__version__,
        "n": dyn.system.n_states,
        "m": dyn.system.n_controls,
        "p": dyn.system.n_outputs,
        "position": list(cons.position),
        "polys": [int(H.shape[0]) for H, _ in cons.polytopes],
        "risk": risk,
        "check": check,
        "grid": N,
        "cflags": _cflags(),
        "inputs": [
            [name, sp.size1(), sp.size2(), sp.get_triplet()[0], sp.get_triplet()[1]]
            for name, sp in zip(layout.names, layout.sparsity)
        ],
    }
    text = json.dumps(spec, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


# --------------------------------------------------------------------------- symbolic
def _select(cands, key):
    """Pick, by largest ``key``, one tuple of SX expressions out of ``cands``."""
    best, best_key = cands[0], key[0]
    for cand, k in zip(cands[1:], key[1:]):
        take = k > best_key
        best = tuple(ca.if_else(take, a, b) for a, b in zip(cand, best))
        best_key = ca.if_else(take, k, best_key)
    return best


def _terms_outputs(margin, sigma, dmargin, dsigma, c, lam, risk, check):
    h = margin - c * sigma
    hdot = dmargin - c * dsigma
    g = hdot + lam * h
    r = capacity(margin, sigma, dmargin, dsigma, lam, check) if risk == "tight" else None
    return h, g, r


def _constraint_outputs(sym, cons, x, S, L, bd, u, K, c, lam, risk, check):
    """``h``, ``ḣ + λh`` (and the tight capacities) of every constraint at one grid point,
    from the belief ``(x, Σ, Λ)``, its rate ``ḃ = (ẋ, vec Σ̇, vec Λ̇)`` and the kernel's
    constraint inputs ``sym`` (the same for every belief model)."""
    n, m = x.shape[0], u.shape[0]
    state_fn, ctrl_fn = barrier_functions(n, m)
    pos = list(cons.position)
    p = x[pos]

    def lift(a_ws):
        return ca.vertcat(*[a_ws[pos.index(i)] if i in pos else 0 for i in range(n)])

    hs, gs, rs = [], [], []
    k = 0

    def emit(terms):
        nonlocal k
        h, g, r = _terms_outputs(*terms, c[k], lam, risk, check)
        hs.append(h)
        gs.append(g)
        rs.append(r)
        k += 1

    # 1. boxes: the Euclidean closest point. Inside a box no half-space separates; every
    #    face then has margin <= 0 and the face of largest margin is reported (h <= 0).
    for i in range(cons.n_boxes):
        lo, hi = sym["box_lo"][:, i], sym["box_hi"][:, i]
        q = ca.fmin(ca.fmax(p, lo), hi)
        dv = p - q
        d2 = ca.dot(dv, dv)
        outside = d2 > 1e-24
        a_out = dv / ca.sqrt(ca.if_else(outside, d2, 1))
        terms = state_fn(x, S, L, bd, lift(a_out), ca.dot(a_out, q))
        inside = ca.fmax(ca.mmax(p - hi), ca.mmax(lo - p))
        emit(tuple(ca.if_else(outside, t, z) for t, z in zip(terms, (inside, 0, 0, 0))))
    # 2. general polytopes: the face of largest margin.
    for i, (H, _) in enumerate(cons.polytopes):
        Hs, gsym = sym[f"poly_H{i}"], sym[f"poly_g{i}"]
        cands = [(Hs[:, j], gsym[j]) for j in range(H.shape[0])]
        keys = [ca.dot(Hs[:, j], p) - gsym[j] for j in range(H.shape[0])]
        a_ws, gam = _select(cands, keys)
        emit(state_fn(x, S, L, bd, lift(a_ws), gam))
    # 3. state half-spaces.
    for i in range(cons.alpha.shape[0]):
        emit(state_fn(x, S, L, bd, sym["alpha"][:, i], sym["gamma"][i]))
    # 4. control faces.
    for i in range(cons.beta.shape[0]):
        emit(ctrl_fn(x, S, L, bd, u, K, sym["beta"][:, i], sym["eta"][i]))
    return hs, gs, rs


def _build_functions(dyn, cons, layout, risk, check, name):
    sym = {nm: ca.SX.sym(nm, sp) for nm, sp in zip(layout.names, layout.sparsity)}
    x0, S0, L0, u = sym["x0"], sym["S0"], sym["L0"], sym["u"]
    A, B, D, K = sym["A"], sym["B"], sym["D"], sym["K"]
    Phi, Psi, W, Pcl = sym["Phi"], sym["Psi"], sym["W"], sym["Phi_cl"]
    c, lam = sym["c"], sym["lam"]
    S0s = 0.5 * (S0 + S0.T)
    L0s = 0.5 * (L0 + L0.T)

    # Belief at the grid point and its time derivative (Theorem 1).
    x = ca.mtimes(Phi, x0) + ca.mtimes(Psi, u)
    S = ca.mtimes(ca.mtimes(Phi, S0s), Phi.T) + W
    L = ca.mtimes(ca.mtimes(Pcl, L0s), Pcl.T)
    xd, Sd, Ld = belief_rhs(A, B, D, K, x, S, L, u)
    # The barrier terms and their rates along ḃ (one symbolic derivative, barriers.py).
    bd = ca.vertcat(xd, ca.vec(Sd), ca.vec(Ld))
    hs, gs, rs = _constraint_outputs(sym, cons, x, S, L, bd, u, K, c, lam, risk, check)

    outs = [ca.vertcat(*hs), ca.vertcat(*gs)]
    out_names = ["h", "cond"]
    if risk == "tight":
        r = ca.vertcat(*rs)
        outs += [r, ca.sum1(0.5 * (1 - ca.erf(r / np.sqrt(2.0))))]
        out_names += ["cap", "risk"]
    args = [sym[nm] for nm in layout.names]
    point = ca.Function(f"{name}_point", args, outs, layout.names, out_names,
                        {"cse": True})
    Sp, Lp = kalman_jump(sym["C"], sym["R"], S, L)
    measured = sym["meas"] > 0.5
    Sp, Lp = ca.if_else(measured, Sp, S), ca.if_else(measured, Lp, L)
    jump_args = [x0, S0, L0, u, Phi, Psi, W, Pcl, sym["C"], sym["R"], sym["meas"]]
    jump = ca.Function(
        f"{name}_jump", jump_args, [x, 0.5 * (Sp + Sp.T), 0.5 * (Lp + Lp.T)],
        ["x0", "S0", "L0", "u", "Phi", "Psi", "W", "Phi_cl", "C", "R", "meas"],
        ["x", "Sigma", "Lambda"], {"cse": True},
    )
    return point, jump


def _build_interval(dyn, cons, layout, risk, check, name, N):
    """The whole interval as one function: the point kernel mapped over ``N`` grid points
    (a compact loop in the generated C), or with ``check="certified"`` the sub-interval kernel
    mapped over the ``N − 1`` pairs of neighbours, and the jump at the end."""
    point, jump = _build_functions(dyn, cons, layout, risk, check, name)
    args = [ca.MX.sym(nm, sp if shared else ca.horzcat(*[ca.DM(sp, 1)] * N).sparsity())
            for nm, sp, shared in zip(layout.names, layout.sparsity, layout.shared)]
    a = dict(zip(layout.names, args))
    n, m = dyn.system.n_states, dyn.system.n_controls
    if check == "certified":
        grid = _certified_grid(dyn, cons, layout, risk, name, N, a)
    else:
        grid = point.map(N, layout.shared, [False] * point.n_out())(*args)
    last = {nm: a[nm][:, (N - 1) * w:N * w] for nm, w in
            (("Phi", n), ("Psi", m), ("W", n), ("Phi_cl", n))}
    end = jump(a["x0"], a["S0"], a["L0"], a["u"], last["Phi"], last["Psi"], last["W"],
               last["Phi_cl"], a["C"], a["R"], a["meas"])
    if check == "certified":
        names = ["lower"] + (["cap", "risk"] if risk == "tight" else [])
    else:
        names = ["h", "cond"] + (["cap", "risk"] if risk == "tight" else [])
    return ca.Function(name, args, [*grid, *end], layout.names,
                       names + ["x", "Sigma", "Lambda"])


def _certified_grid(dyn, cons, layout, risk, name, N, a):
    """The certified bounds of the ``N − 1`` sub-intervals of one interval: the belief, its
    derivatives and the norms of its second derivatives at every grid point (one map over
    ``N``), then the bounds of each pair of neighbours (one map over ``N − 1``)."""
    points, pairs, ends, starts = _build_certified(dyn, cons, layout, risk, name)
    n = dyn.system.n_states
    at = points.map(N, [True] * 8 + [False] * 4, [False] * points.n_out())(
        *(a[nm] for nm in points.name_in()))
    vals = dict(zip(points.name_out(), at))
    width = {nm: (n if vals[nm].shape[1] == n * N else 1) for nm in vals}
    first = [vals[nm][:, : (N - 1) * width[nm]] for nm in starts]
    second = [vals[nm][:, width[nm]:] for nm in ends]
    # ‖Σ⁽⁴⁾‖_F, ‖Λ⁽⁴⁾‖_F once at the interval's start, grown to each sub-interval
    A, K = a["A"], a["K"]
    Acl = A - ca.mtimes(a["B"], K)
    lyap = lambda F, M: ca.mtimes(F, M) + ca.mtimes(M, F.T)  # noqa: E731
    S1 = lyap(A, 0.5 * (a["S0"] + a["S0"].T)) + a["D"]
    L4 = 0.5 * (a["L0"] + a["L0"].T)
    for _ in range(4):
        L4 = lyap(Acl, L4)
    n4 = ca.vertcat(ca.norm_fro(lyap(A, lyap(A, lyap(A, S1)))), ca.norm_fro(L4))
    fourth = a["grow"] * ca.repmat(n4, 1, N - 1)
    shared = [nm for nm in pairs.name_in() if nm in layout.names]
    out = pairs.map(N - 1, [False] * (len(first) + len(second) + 1) + [True] * len(shared),
                    [False] * pairs.n_out())(*first, *second, fourth,
                                             *(a[nm] for nm in shared))
    return list(out) if isinstance(out, list | tuple) else [out]


def _build_certified(dyn, cons, layout, risk, name):
    """The two stages of the certified check (SX; the numpy twin is
    :func:`certified_reference` with the continuous-time model's flow).

    Returns ``points`` (belief quantities at one grid point), ``pairs`` (the bounds of one
    sub-interval from the quantities at its two ends) and the names of the ``points``
    outputs that ``pairs`` takes at the end and at the start of the sub-interval."""
    n = dyn.system.n_states
    sym = {nm: ca.SX.sym(nm, sp) for nm, sp in zip(layout.names, layout.sparsity)}
    x0, S0, L0, u = sym["x0"], sym["S0"], sym["L0"], sym["u"]
    A, B, D, K = sym["A"], sym["B"], sym["D"], sym["K"]
    Acl = A - ca.mtimes(B, K)
    S0s, L0s = 0.5 * (S0 + S0.T), 0.5 * (L0 + L0.T)
    Phi, Pcl = sym["Phi"], sym["Phi_cl"]
    x = ca.mtimes(Phi, x0) + ca.mtimes(sym["Psi"], u)
    S = ca.mtimes(ca.mtimes(Phi, S0s), Phi.T) + sym["W"]
    Lm = ca.mtimes(ca.mtimes(Pcl, L0s), Pcl.T)
    xd = ca.mtimes(A, x) + ca.mtimes(B, u)
    Sd = ca.mtimes(A, S) + ca.mtimes(S, A.T) + D
    Ld = ca.mtimes(Acl, Lm) + ca.mtimes(Lm, Acl.T)
    lyap = lambda F, M: ca.mtimes(F, M) + ca.mtimes(M, F.T)  # noqa: E731
    Sdd, Ldd = lyap(A, Sd), lyap(Acl, Ld)
    controls = cons.beta.shape[0] > 0
    point_in = ["x0", "S0", "L0", "u", "A", "B", "D", "K", "Phi", "Psi", "W", "Phi_cl"]
    point_out = {"x": x, "G": S + Lm, "Gdd": Sdd + Ldd, "xdd": ca.mtimes(A, xd),
                 "yn": ca.sqrt(ca.dot(x, x) + ca.dot(u, u))}
    if controls:
        point_out.update(L=Lm, Ldd=Ldd)
    points = ca.Function(f"{name}_cert_points", [sym[nm] for nm in point_in],
                         list(point_out.values()), point_in, list(point_out), {"cse": True})

    # the pair stage
    ends = ["x", "G", "Gdd"] + (["L", "Ldd"] if controls else [])
    starts = [nm for nm in point_out]
    pa = {nm: ca.SX.sym(nm, point_out[nm].sparsity()) for nm in starts}
    pb = {nm: ca.SX.sym(nm + "_b", point_out[nm].sparsity()) for nm in ends}
    c, kap = sym["c"], sym["kap"]
    k1, step = kap[0], kap[1]              # CertificationFlow.constants, the sub-step δt
    fourth = ca.SX.sym("fourth", 2)        # sup ‖Σ⁽⁴⁾‖_F, sup ‖Λ⁽⁴⁾‖_F on the sub-interval
    A2 = ca.mtimes(A, A)
    M3 = ca.vertcat(ca.mtimes(A2, A).T, ca.mtimes(A2, B).T)
    xa, xb = pa["x"], pb["x"]
    lows, caps = [], []
    pos = list(cons.position)
    p = 0.5 * (xa[pos] + xb[pos])

    def lift(a_ws):
        return ca.vertcat(*[a_ws[pos.index(i)] if i in pos else 0 for i in range(n)])

    def state(alpha, gamma, k):
        q = lambda M: ca.dot(alpha, ca.mtimes(M, alpha))  # noqa: E731
        ma, mb = ca.dot(alpha, xa) - gamma, ca.dot(alpha, xb) - gamma
        var_m = ca.norm_2(ca.mtimes(M3, alpha)) * k1 * pa["yn"]
        s4 = (fourth[0] + fourth[1]) * ca.dot(alpha, alpha)
        return certified_bounds(ma, mb, ca.dot(alpha, pa["xdd"]) + var_m, q(pa["G"]),
                                q(pb["G"]), q(pa["Gdd"]), q(pb["Gdd"]), 0, s4, c[k], step)

    k = 0
    for i in range(cons.n_boxes):
        lo, hi = sym["box_lo"][:, i], sym["box_hi"][:, i]
        qpt = ca.fmin(ca.fmax(p, lo), hi)
        dv = p - qpt
        d2 = ca.dot(dv, dv)
        outside = d2 > 1e-24
        a_out = dv / ca.sqrt(ca.if_else(outside, d2, 1))
        low, cap = state(lift(a_out), ca.dot(a_out, qpt), k)
        inside = ca.fmax(ca.mmax(p - hi), ca.mmax(lo - p))
        lows.append(ca.if_else(outside, low, inside))
        caps.append(ca.if_else(outside, cap, -BIG))
        k += 1
    for i, (H, _) in enumerate(cons.polytopes):
        Hs, gsym = sym[f"poly_H{i}"], sym[f"poly_g{i}"]
        cands = [(Hs[:, j], gsym[j]) for j in range(H.shape[0])]
        keys = [ca.dot(Hs[:, j], p) - gsym[j] for j in range(H.shape[0])]
        a_ws, gam = _select(cands, keys)
        low, cap = state(lift(a_ws), gam, k)
        lows.append(low)
        caps.append(cap)
        k += 1
    for i in range(cons.alpha.shape[0]):
        low, cap = state(sym["alpha"][:, i], sym["gamma"][i], k)
        lows.append(low)
        caps.append(cap)
        k += 1
    for i in range(cons.beta.shape[0]):
        w = ca.mtimes(K.T, sym["beta"][:, i])
        qs = [ca.dot(w, ca.mtimes(M, w))
              for M in (pa["L"], pb["L"], pa["Ldd"], pb["Ldd"])]
        mu = ca.dot(sym["beta"][:, i], u) - sym["eta"][i]
        low, cap = certified_bounds(mu, mu, 0, *qs, 0, fourth[1] * ca.dot(w, w), c[k], step)
        lows.append(low)
        caps.append(cap)
        k += 1
    outs, out_names = [ca.vertcat(*lows)], ["lower"]
    if risk == "tight":
        r = ca.vertcat(*caps)
        outs += [r, ca.sum1(0.5 * (1 - ca.erf(r / np.sqrt(2.0))))]
        out_names += ["cap", "risk"]
    shared = [nm for nm, sh in zip(layout.names, layout.shared) if sh and nm != "grow"]
    args = ([pa[nm] for nm in starts] + [pb[nm] for nm in ends] + [fourth]
            + [sym[nm] for nm in shared])
    arg_names = starts + [nm + "_b" for nm in ends] + ["fourth"] + shared
    pairs = ca.Function(f"{name}_cert_pairs", args, outs, arg_names, out_names, {"cse": True})
    return points, pairs, ends, starts


def _compile(functions, name, cc, out):
    """Generate C for ``functions`` and compile it with ``cc`` into the library ``out``."""
    with tempfile.TemporaryDirectory(prefix="symgbt-") as tmp:
        cg = ca.CodeGenerator(f"{name}.c", {"with_header": False})
        for f in functions:
            cg.add(f)
        cg.generate(tmp + os.sep)
        cmd = [cc, *_cflags(), "-fPIC", "-shared", str(Path(tmp) / f"{name}.c"), "-o",
               str(out), "-lm"]
        try:
            res = subprocess.run(cmd, capture_output=True, text=True)
        except OSError as exc:
            raise KernelCompileError(f"the C compiler {cc!r} could not be run ({exc}); set CC "
                                     "to a working compiler.") from None
        if res.returncode != 0:
            first = next((ln for ln in res.stderr.splitlines() if "error" in ln.lower()),
                         res.stderr.strip().splitlines()[0] if res.stderr.strip() else "")
            raise KernelCompileError(
                f"compiling the interval kernel with {cc!r} failed (exit {res.returncode})"
                + (f": {first.strip()}" if first else "") + "; set CC to a working compiler.",
                details=f"{' '.join(cmd)}\n{res.stderr}")


# --------------------------------------------------------------------------- kernel
class IntervalKernel:
    """Evaluate one measurement interval: barriers on the grid and the end-of-interval jump.

    Parameters
    ----------
    dynamics : BeliefDynamics or DiscreteBeliefDynamics
        Belief dynamics: the system and the feedback gain ``K``.
    constraints : Constraints
        The constraints (see :meth:`symgbt.constraints.Constraints.build`).
    quantiles : array_like, shape (M,)
        ``c(δ_j)`` of each constraint (used by ``h`` and ``ḣ + λh``). In ``risk="tight"``
        mode the capacities are returned as well.
    substeps : int
        Grid sub-steps ``m`` per interval.
    barrier_rate : float, optional
        ``λ``; by default ``1 / δt = m / Δt``.
    risk : {"uniform", "tight"}
        ``"tight"`` adds the capacity of every constraint and the needed total risk per grid
        point to the outputs.
    check : {"barrier", "dense", "certified"}
        Whether the tight capacities include the barrier condition; ``"certified"`` returns,
        for every sub-interval and constraint, a certified lower bound of ``h`` over the whole
        sub-interval instead of values at the grid points (the continuous-time flow
        ``Λ' = (A − BK)Λ + Λ(A − BK)ᵀ``; see :func:`certified_reference`).
    backend : {"auto", "jit", "sx"}
        ``"jit"`` compiles with the C compiler, ``"sx"`` uses CasADi's SX virtual machine,
        ``"auto"`` compiles when a compiler is found and warns otherwise.
    tables : FlowTables, optional
        Grid tables to use instead of ``dynamics.flow_tables(substeps)``; the grid then has
        ``len(tables.taus)`` points. The discrete-time model passes its two-point grid
        ``(I, F)`` here (required for a :class:`~symgbt.DiscreteBeliefDynamics`).
    gain_set : sequence of (K, Phi_cl), optional
        Other gains (each with its closed-loop table ``Φ_cl`` on the grid) to be loaded
        later (:meth:`gain_buffers`, :meth:`load`) without a recompile: ``K`` and ``Φ_cl``
        are compiled with the union of their sparsity patterns.

    Raises
    ------
    KernelCompileError
        When the C compiler fails on the generated code.
    """

    def __init__(self, dynamics, constraints, quantiles, substeps=10, barrier_rate=None,
                 risk="uniform", check="barrier", backend="auto", tables=None,
                 gain_set=None):
        if not isinstance(dynamics, BeliefDynamics | DiscreteBeliefDynamics):
            raise ArgumentTypeError(
                "dynamics must be a BeliefDynamics or DiscreteBeliefDynamics; got "
                f"{type(dynamics).__name__}.", "dynamics")
        if not isinstance(constraints, Constraints):
            raise ArgumentTypeError(
                f"constraints must be Constraints; got {type(constraints).__name__}.",
                "constraints")
        self.risk = as_choice("risk", risk, RISKS)
        self.check = as_choice("check", check, CHECKS)
        as_choice("backend", backend, ("auto", "jit", "sx"))
        self.dynamics, self.constraints = dynamics, constraints
        self.substeps = as_positive("substeps", substeps, integer=True)
        if tables is None:
            if not isinstance(dynamics, BeliefDynamics):
                raise ArgumentTypeError("tables must be given for a DiscreteBeliefDynamics "
                                        "(its two-point grid_tables()); got None.", "tables")
            tables = dynamics.flow_tables(self.substeps)
        elif not isinstance(tables, FlowTables):
            raise ArgumentTypeError(f"tables must be FlowTables; got {type(tables).__name__}.",
                                    "tables")
        self.tables = tables
        dt = dynamics.system.dt
        self.barrier_rate = (self.substeps / dt if barrier_rate is None
                             else as_positive("barrier_rate", barrier_rate))
        M = constraints.n_constraints
        self.quantiles = _certifiable(as_vector("quantiles", quantiles, size=M), self.check)
        self._layout = _build_layout(dynamics, constraints, self.tables, self.check,
                                     gain_set)
        N = self.tables.taus.shape[0]
        key = _signature(dynamics, constraints, self._layout, risk, check, N)
        self.name = f"symgbt_{key}"
        self._function = self._load(backend)
        self._setup_buffers(N, M)

    # ---------------------------------------------------------- construction
    def _load(self, backend):
        """The interval function: from the disk cache, freshly compiled, or on the SX VM."""
        global _WARNED_NO_CC
        if backend != "sx":
            so = _cache.lookup(self.name)
            if so is not None:
                self.backend, self.library = "jit", so
                return ca.external(self.name, str(so))
        N = self.tables.taus.shape[0]
        fn = _build_interval(self.dynamics, self.constraints, self._layout, self.risk,
                             self.check, self.name, N)
        if backend != "sx":
            cc = _find_compiler()
            if cc is None and backend == "jit":
                raise ArgumentError("backend='jit' needs a C compiler (set CC); none was found.",
                                    "backend")
            so = None if cc is None else _cache.store(
                self.name, lambda out: _compile([fn], self.name, cc, out))
            if so is not None:
                log.info("compiled interval kernel %s", so)
                self.backend, self.library = "jit", so
                return ca.external(self.name, str(so))
            if backend == "auto" and not _WARNED_NO_CC:
                why = ("no C compiler found" if cc is None
                       else "no directory could be written for the compiled kernel")
                warnings.warn(f"{why}: the interval kernel runs on CasADi's SX virtual machine "
                              "(slower); set CC to a compiler and SYMGBT_CACHE_DIR to a "
                              "writable directory to compile it.", RuntimeWarning, stacklevel=3)
                _WARNED_NO_CC = True
        self.backend, self.library = "sx", None
        return fn

    def _setup_buffers(self, N, M):
        lay, s, cons, tab = self._layout, self.dynamics.system, self.constraints, self.tables
        n, m = s.n_states, s.n_controls
        sp = dict(zip(lay.names, lay.sparsity))

        def stacked(name, T):
            return np.concatenate([_pack(T[j], sp[name]) for j in range(N)])

        values = {
            "x0": np.zeros(n), "S0": np.zeros(n * n), "L0": np.zeros(n * n), "u": np.zeros(m),
            "A": _pack(s.A, sp["A"]), "B": _pack(s.B, sp["B"]),
            "D": _pack(s.process_noise, sp["D"]), "K": _pack(self.dynamics.K, sp["K"]),
            "C": _pack(s.C, sp["C"]), "R": _pack(s.R, sp["R"]), "meas": np.ones(1),
            "Phi": stacked("Phi", tab.Phi), "Psi": stacked("Psi", tab.Psi),
            "W": stacked("W", tab.W), "Phi_cl": stacked("Phi_cl", tab.Phi_cl),
            "box_lo": np.ascontiguousarray(cons.box_lo.ravel()),
            "box_hi": np.ascontiguousarray(cons.box_hi.ravel()),
            "alpha": _pack(cons.alpha.T, sp["alpha"]), "gamma": cons.gamma.copy(),
            "beta": _pack(cons.beta.T, sp["beta"]), "eta": cons.eta.copy(),
            "c": self.quantiles.copy(), "lam": np.array([self.barrier_rate]),
        }
        if self.check == "certified":
            values["kap"], values["grow"] = self._certification_constants()
        for i, (H, g) in enumerate(cons.polytopes):
            values[f"poly_H{i}"] = np.ascontiguousarray(H.ravel())  # (d, k) column-major
            values[f"poly_g{i}"] = np.ascontiguousarray(g, dtype=float)
        self._in = {k: np.ascontiguousarray(v, dtype=float) for k, v in values.items()}
        self._x0, self._S0, self._L0, self._u = (self._in[k] for k in ("x0", "S0", "L0", "u"))
        self._R, self._meas = self._in["R"], self._in["meas"]
        self._S0v, self._L0v = self._S0.reshape(n, n), self._L0.reshape(n, n)
        # Mapped outputs: (M, N) column-major == (N, M) row-major.
        tight = self.risk == "tight"
        if self.check == "certified":   # per sub-interval: lower bounds (and capacities, risk)
            shapes = [(N - 1, M)] + ([(N - 1, M), (N - 1,)] if tight else [])
        else:
            shapes = [(N, M), (N, M)] + ([(N, M), (N,)] if tight else [])
        self._out = [np.zeros(sh) for sh in shapes]
        self._xe, self._Se, self._Le = np.zeros(n), np.zeros((n, n)), np.zeros((n, n))
        o = self._out
        if self.check == "certified":
            self._result = IntervalOutput(o[0], None, o[1] if tight else None,
                                          o[2] if tight else None, self._xe, self._Se, self._Le)
        else:
            self._result = IntervalOutput(o[0], o[1], o[2] if tight else None,
                                          o[3] if tight else None, self._xe, self._Se, self._Le)
        self._buf, self._eval = bind_buffers(self._function, [self._in[nm] for nm in lay.names],
                                             [*o, self._xe, self._Se, self._Le])

    def _certification_constants(self):
        s = self.dynamics.system
        n = s.n_states
        flow = CertificationFlow(self.tables, s.A - s.B @ self.dynamics.K, self.tables.Phi_cl,
                                 np.eye(n), np.eye(n), self.dynamics.K.T)
        k1, growth = flow.constants(s)
        return (np.array([k1, self.tables.taus[1] - self.tables.taus[0]]),
                _pack(growth.T, self._layout.sparsity[self._layout.names.index("grow")]))

    # ---------------------------------------------------------- evaluation
    def gain_buffers(self, K, Phi_cl):
        """The kernel's inputs for another feedback gain, packed once for :meth:`load`.

        Parameters
        ----------
        K : ndarray, shape (m, n)
            The gain.
        Phi_cl : ndarray, shape (N, n, n)
            The closed-loop flow ``e^{(A − BK)τ_j}`` on the grid (the gain's tables).

        Returns
        -------
        dict
        """
        sp = dict(zip(self._layout.names, self._layout.sparsity))
        N = self.tables.taus.shape[0]
        out = {"K": _pack(K, sp["K"]),
               "Phi_cl": np.concatenate([_pack(Phi_cl[j], sp["Phi_cl"]) for j in range(N)])}
        for name, v in out.items():
            if v.shape != self._in[name].shape or not np.allclose(
                    _unpack_check(K if name == "K" else Phi_cl, sp[name], N, name == "K"), 0):
                raise ArgumentError(f"{name} must fit the kernel's sparsity pattern; build "
                                    "the kernel with the gain in its gain_set.", name)
        return out

    def load(self, buffers):
        """Copy input buffers into the kernel's inputs.

        Parameters
        ----------
        buffers : dict
            From :meth:`gain_buffers`.
        """
        for name, v in buffers.items():
            self._in[name][:] = v

    def set_measurement(self, R):
        """The measurement at the interval's end, for the next calls.

        Parameters
        ----------
        R : ndarray, shape (p, p), or None
            Its covariance; None for no measurement (no jump).
        """
        if R is None:
            self._meas[0] = 0.0
        else:
            self._meas[0] = 1.0
            self._R[:] = R.ravel(order="F")

    def set_quantiles(self, quantiles):
        """Replace the quantiles ``c(δ_j)`` without rebuilding anything.

        Parameters
        ----------
        quantiles : array_like, shape (M,)
            New quantiles.
        """
        q = _certifiable(as_vector("quantiles", quantiles, size=self.constraints.n_constraints),
                         self.check)
        self._in["c"][:] = q
        self.quantiles = q

    def __call__(self, mean, Sigma, Lambda, u):
        """Evaluate one interval.

        Parameters
        ----------
        mean : array_like, shape (n,)
            Mean at the interval's start.
        Sigma, Lambda : array_like, shape (n, n)
            Covariances at the interval's start (after the previous update).
        u : array_like, shape (m,)
            Nominal control of the interval.

        Returns
        -------
        IntervalOutput
            Views of internal buffers, overwritten by the next call (use ``.copy()``).
        """
        self._x0[:] = mean
        self._S0v[...] = Sigma
        self._L0v[...] = Lambda
        self._u[:] = u
        self._eval()
        return self._result

    def evaluate_loaded(self):
        """Evaluate with the inputs already in the buffers (the fast path)."""
        self._eval()
        return self._result

    @property
    def inputs(self):
        """The input buffers ``(mean, Sigma (flat), Lambda (flat), u)`` for in-place writes."""
        return self._x0, self._S0, self._L0, self._u

    def __getstate__(self):
        raise TypeError("IntervalKernel holds compiled code and cannot be pickled; "
                        "rebuild it from its dynamics and constraints.")

    def __repr__(self):
        c = self.constraints
        return (f"IntervalKernel(backend={self.backend!r}, M={c.n_constraints}, "
                f"substeps={self.substeps}, risk={self.risk!r}, check={self.check!r})")


# --------------------------------------------------------------------------- linearised
def _linearised_layout(system, cons):
    n, m, p = system.n_states, system.n_controls, system.n_outputs
    lay = _Layout()
    dense = lambda r, c: np.ones((r, c), dtype=bool)  # noqa: E731
    for name, shape in (("x0", (n, 1)), ("S0", (n, n)), ("L0", (n, n)), ("u", (m, 1)),
                        ("K", (m, n)), ("D", (n, n)), ("R", (p, p)), ("meas", (1, 1)),
                        ("length", (1, 1))):
        lay.add(name, dense(*shape))
    _constraint_layout(lay, cons, n, m)
    return lay


def _build_linearised(system, cons, layout, risk, check, name, N, internal_steps):
    """The interval of the linearised belief: ``N − 1`` grid steps accumulated (a loop in
    the generated C), the barriers at the ``N`` grid points (a mapped point function) and
    the Kalman update at the end with ``C = ∂h/∂x`` at the nominal."""
    n = system.n_states
    step, rhs = linearised_step(system, internal_steps)
    sym = {nm: ca.SX.sym(nm, sp) for nm, sp in zip(layout.names, layout.sparsity)}
    y = ca.SX.sym("y", n * (2 * n + 1))
    u, K, D = sym["u"], sym["K"], sym["D"]
    x = y[:n]
    S = ca.reshape(y[n:n + n * n], n, n)
    L = ca.reshape(y[n + n * n:], n, n)
    bd = rhs(y, u, K, D)
    hs, gs, rs = _constraint_outputs(sym, cons, x, S, L, bd, u, K, sym["c"], sym["lam"],
                                     risk, check)
    outs, out_names = [ca.vertcat(*hs), ca.vertcat(*gs)], ["h", "cond"]
    if risk == "tight":
        r = ca.vertcat(*rs)
        outs += [r, ca.sum1(0.5 * (1 - ca.erf(r / np.sqrt(2.0))))]
        out_names += ["cap", "risk"]
    point_in = ["y"] + [nm for nm in layout.names if nm not in
                        ("x0", "S0", "L0", "R", "meas", "length")]
    point = ca.Function(f"{name}_point", [y] + [sym[nm] for nm in point_in[1:]], outs,
                        point_in, out_names, {"cse": True})
    Cx = system.measurement(x)[1]
    Sp, Lp = kalman_jump(Cx, sym["R"], S, L)
    measured = sym["meas"] > 0.5
    Sp, Lp = ca.if_else(measured, Sp, S), ca.if_else(measured, Lp, L)
    jump = ca.Function(f"{name}_jump", [y, sym["R"], sym["meas"]],
                       [x, 0.5 * (Sp + Sp.T), 0.5 * (Lp + Lp.T)], ["y", "R", "meas"],
                       ["x", "Sigma", "Lambda"], {"cse": True})
    # the interval in MX: accumulate the grid, map the point function over it
    args = [ca.MX.sym(nm, sp) for nm, sp in zip(layout.names, layout.sparsity)]
    a = dict(zip(layout.names, args))
    sym0 = lambda M: 0.5 * (M + M.T)  # noqa: E731
    y0 = ca.vertcat(a["x0"], ca.vec(sym0(a["S0"])), ca.vec(sym0(a["L0"])))
    acc = step.mapaccum(f"{name}_grid", N - 1)
    Y = acc(y0, a["u"], a["K"], a["D"], a["length"] / (N - 1))
    grid = ca.horzcat(y0, Y)
    shared = [a[nm] for nm in point_in[1:]]
    mapped = point.map(N, [False] + [True] * len(shared), [False] * point.n_out())
    res = mapped(grid, *shared)
    res = list(res) if isinstance(res, list | tuple) else [res]
    end = jump(grid[:, N - 1], a["R"], a["meas"])
    return ca.Function(name, args, [*res, *end], layout.names,
                       out_names + ["x", "Sigma", "Lambda"])


def bind_buffers(function, inputs, outputs):
    """Bind preallocated arrays to a CasADi function's inputs and outputs (in order).

    Parameters
    ----------
    function : casadi.Function
        The function.
    inputs, outputs : sequence of ndarray
        Contiguous arrays holding each argument's and result's non-zeros (column-major).

    Returns
    -------
    buffer : casadi.FunctionBuffer
        Keep it alive while calling.
    evaluate : callable
        Evaluates the function on the bound arrays, in place.
    """
    for a in (*inputs, *outputs):
        if not a.flags.c_contiguous:    # a reshaped copy would be bound, not the array
            raise ValueError("buffers must be contiguous arrays; got a strided view.")
    buf, evaluate = function.buffer()
    for i, a in enumerate(inputs):
        buf.set_arg(i, memoryview(a.reshape(-1)))
    for i, a in enumerate(outputs):
        buf.set_res(i, memoryview(a.reshape(-1)))
    return buf, evaluate


def compiled_function(name, build, backend="auto"):
    """A CasADi function compiled to C and loaded from the disk cache (or built by
    ``build()`` and compiled now), else, without a compiler, ``build()`` itself on the SX
    virtual machine (one warning).

    Parameters
    ----------
    name : str
        The cache entry (a signature of everything compiled in).
    build : callable
        ``build() -> casadi.Function`` named ``name``.
    backend : {"auto", "jit", "sx"}
        As for :class:`IntervalKernel`.

    Returns
    -------
    function : casadi.Function
    backend : str
        ``"jit"`` or ``"sx"``.
    library : Path or None
    """
    global _WARNED_NO_CC
    if backend != "sx":
        so = _cache.lookup(name)
        if so is not None:
            return ca.external(name, str(so)), "jit", so
    fn = build()
    if backend != "sx":
        cc = _find_compiler()
        if cc is None and backend == "jit":
            raise ArgumentError("backend='jit' needs a C compiler (set CC); none was found.",
                                "backend")
        so = None if cc is None else _cache.store(name, lambda out: _compile([fn], name, cc,
                                                                              out))
        if so is not None:
            log.info("compiled %s", so)
            return ca.external(name, str(so)), "jit", so
        if backend == "auto" and not _WARNED_NO_CC:
            warnings.warn("no C compiler or writable cache directory: compiled functions run "
                          "on CasADi's SX virtual machine (slower); set CC and "
                          "SYMGBT_CACHE_DIR to compile them.", RuntimeWarning, stacklevel=3)
            _WARNED_NO_CC = True
    return fn, "sx", None


def signature(spec):
    """A short hash of a JSON-able specification with the kernel sources and versions (the
    cache key of a compiled function).

    Parameters
    ----------
    spec : dict
        What is compiled in.

    Returns
    -------
    str
    """
    full = dict(spec, version=__version__, sources=_KERNEL_SOURCES, casadi=ca.__version__,
                cflags=_cflags())
    return hashlib.sha256(json.dumps(full, sort_keys=True).encode()).hexdigest()[:16]


class LinearisedKernel:
    """The compiled interval kernel of the belief linearised along the nominal of a
    :class:`~symgbt.NonlinearSystem` (:class:`symgbt.models.ContinuousNonlinear`).

    From the belief at the interval's start, the nominal control and the interval's gain,
    it integrates mean, ``Σ`` and ``Λ`` over the grid of ``m`` sub-steps
    (:func:`linearised_step`: ``internal_steps`` RK4 steps per sub-step), evaluates ``h``
    and ``ḣ + λh`` of every constraint at every grid point with ``ḣ`` by AD along the
    right-hand side, as the LTI kernel does, and the Kalman update at the end. Inputs
    that change without a recompile: the belief, control, gain, diffusion, ``R``, the
    interval's length and the constraint data; compiled in: ``f``'s expression (its
    structure keys the disk cache), dimensions, ``m`` and ``internal_steps``.

    Parameters
    ----------
    system : NonlinearSystem
        The system.
    constraints : Constraints
        The constraints.
    quantiles : array_like, shape (M,)
        ``c(δ_j)``.
    substeps : int
        Grid sub-steps ``m``.
    internal_steps : int, optional
        RK4 steps per sub-step; :data:`symgbt.dynamics.INTERNAL_STEPS` (the model's
        trajectories) by default.
    barrier_rate : float, optional
        ``λ``; ``m / Δt`` by default.
    risk : {"uniform", "tight"}
        As for :class:`IntervalKernel`.
    check : {"barrier", "dense"}
        As for :class:`IntervalKernel` (no certified check).
    backend : {"auto", "jit", "sx"}
        As for :class:`IntervalKernel`.
    """

    def __init__(self, system, constraints, quantiles, substeps=10, internal_steps=None,
                 barrier_rate=None, risk="uniform", check="barrier", backend="auto"):
        if not isinstance(constraints, Constraints):
            raise ArgumentTypeError(
                f"constraints must be Constraints; got {type(constraints).__name__}.",
                "constraints")
        self.risk = as_choice("risk", risk, RISKS)
        self.check = as_choice("check", check, ("barrier", "dense"))
        as_choice("backend", backend, ("auto", "jit", "sx"))
        self.system, self.constraints = system, constraints
        self.substeps = as_positive("substeps", substeps, integer=True)
        self.internal_steps = (INTERNAL_STEPS if internal_steps is None else
                               as_positive("internal_steps", internal_steps, integer=True))
        self.barrier_rate = (self.substeps / system.dt if barrier_rate is None
                             else as_positive("barrier_rate", barrier_rate))
        M = constraints.n_constraints
        self.quantiles = as_vector("quantiles", quantiles, size=M)
        self._layout = _linearised_layout(system, constraints)
        N = self.substeps + 1
        self.name = "symgbt_nl_" + signature({
            "system": system.signature, "position": list(constraints.position),
            "polys": [int(H.shape[0]) for H, _ in constraints.polytopes], "risk": self.risk,
            "check": self.check, "grid": N, "internal": self.internal_steps,
            "inputs": [[nm, sp.size1(), sp.size2()] for nm, sp in
                       zip(self._layout.names, self._layout.sparsity)]})
        self._function = self._load(backend, N)
        self._setup_buffers(N, M)

    def _load(self, backend, N):
        fn, self.backend, self.library = compiled_function(
            self.name, lambda: _build_linearised(self.system, self.constraints, self._layout,
                                                 self.risk, self.check, self.name, N,
                                                 self.internal_steps), backend)
        return fn

    def _setup_buffers(self, N, M):
        s, cons, lay = self.system, self.constraints, self._layout
        n, m = s.n_states, s.n_controls
        sp = dict(zip(lay.names, lay.sparsity))
        values = {
            "x0": np.zeros(n), "S0": np.zeros(n * n), "L0": np.zeros(n * n), "u": np.zeros(m),
            "K": np.zeros(m * n), "D": _pack(s.process_noise, sp["D"]),
            "R": _pack(s.R, sp["R"]), "meas": np.ones(1), "length": np.array([s.dt]),
            "box_lo": np.ascontiguousarray(cons.box_lo.ravel()),
            "box_hi": np.ascontiguousarray(cons.box_hi.ravel()),
            "alpha": _pack(cons.alpha.T, sp["alpha"]), "gamma": cons.gamma.copy(),
            "beta": _pack(cons.beta.T, sp["beta"]), "eta": cons.eta.copy(),
            "c": self.quantiles.copy(), "lam": np.array([self.barrier_rate]),
        }
        for i, (H, g) in enumerate(cons.polytopes):
            values[f"poly_H{i}"] = np.ascontiguousarray(H.ravel())
            values[f"poly_g{i}"] = np.ascontiguousarray(g, dtype=float)
        self._in = {k: np.ascontiguousarray(v, dtype=float) for k, v in values.items()}
        self._x0, self._S0, self._L0, self._u, self._K = (
            self._in[k] for k in ("x0", "S0", "L0", "u", "K"))
        self._R, self._meas = self._in["R"], self._in["meas"]
        self._S0v, self._L0v = self._S0.reshape(n, n), self._L0.reshape(n, n)
        self._Kv = self._K.reshape(n, m).T          # column-major (m, n)
        tight = self.risk == "tight"
        shapes = [(N, M), (N, M)] + ([(N, M), (N,)] if tight else [])
        o = self._out = [np.zeros(sh) for sh in shapes]
        self._xe, self._Se, self._Le = np.zeros(n), np.zeros((n, n)), np.zeros((n, n))
        self._result = IntervalOutput(o[0], o[1], o[2] if tight else None,
                                      o[3] if tight else None, self._xe, self._Se, self._Le)
        self._buf, self._eval = bind_buffers(self._function, [self._in[nm] for nm in lay.names],
                                             [*o, self._xe, self._Se, self._Le])

    def set_measurement(self, R):
        """The measurement at the interval's end (None: no update), as
        :meth:`IntervalKernel.set_measurement`.

        Parameters
        ----------
        R : ndarray, shape (p, p), or None
            Its covariance.
        """
        IntervalKernel.set_measurement(self, R)

    def __call__(self, mean, Sigma, Lambda, u, K):
        """Evaluate one interval.

        Parameters
        ----------
        mean : array_like, shape (n,)
            Mean at the interval's start.
        Sigma, Lambda : array_like, shape (n, n)
            Covariances at the interval's start (after the previous update).
        u : array_like, shape (m,)
            Nominal control.
        K : array_like, shape (m, n)
            The interval's feedback gain.

        Returns
        -------
        IntervalOutput
            Views of internal buffers, overwritten by the next call.
        """
        self._x0[:] = mean
        self._S0v[...] = Sigma
        self._L0v[...] = Lambda
        self._u[:] = u
        self._Kv[...] = K
        self._eval()
        return self._result

    def __getstate__(self):
        raise TypeError("LinearisedKernel holds compiled code and cannot be pickled.")

    def __repr__(self):
        return (f"LinearisedKernel(backend={self.backend!r}, M={self.constraints.n_constraints}, "
                f"substeps={self.substeps}, internal_steps={self.internal_steps})")


# --------------------------------------------------------------------------- reference
def interval_reference(dynamics, constraints, quantiles, mean, Sigma, Lambda, u, substeps=10,
                       barrier_rate=None, risk="uniform", check="barrier", tables=None,
                       R=SYSTEM_NOISE):
    """numpy reference of :class:`IntervalKernel` (closed-form derivatives, no CasADi).

    Vectorised over the grid and over the constraints of each kind; ``ḣ`` is written out by
    hand (``ḣ = αᵀẋ̄ − c αᵀΓ̇α / (2σ)``, :meth:`Constraints.state_terms`) rather than taken by
    AD, so the two implementations check each other.

    Parameters
    ----------
    dynamics : BeliefDynamics or DiscreteBeliefDynamics
        Belief dynamics (system and gain).
    constraints : Constraints
        The constraints.
    quantiles : array_like, shape (M,)
        ``c(δ_j)``.
    mean, Sigma, Lambda : array_like
        Belief at the interval's start.
    u : array_like, shape (m,)
        Nominal control.
    substeps : int
        Grid sub-steps.
    barrier_rate : float, optional
        ``λ``; ``m / Δt`` by default.
    risk : {"uniform", "tight"}
        As in :class:`IntervalKernel`.
    check : {"barrier", "dense", "certified"}
        As in :class:`IntervalKernel`, but the values at the grid points are returned for
        ``"certified"`` as for ``"dense"`` (its bounds: :func:`certified_reference`).
    tables : FlowTables, optional
        As in :class:`IntervalKernel`.
    R : ndarray or None, optional
        The measurement covariance at the interval's end (None: no measurement); the
        system's by default (:meth:`IntervalKernel.set_measurement`).

    Returns
    -------
    IntervalOutput
    """
    check = "dense" if check == "certified" else check
    s, K = dynamics.system, dynamics.K
    lam = substeps / s.dt if barrier_rate is None else float(barrier_rate)
    c = np.asarray(quantiles, dtype=float)
    tab = dynamics.flow_tables(substeps) if tables is None else tables
    x0, S0, L0, u = (np.asarray(v, dtype=float) for v in (mean, Sigma, Lambda, u))
    X, S, L = tab.flow(x0, S0, L0, u)                                 # (N, n), (N, n, n)
    G = S + L
    Xd = X @ s.A.T + s.B @ u
    Acl = s.A - s.B @ K
    Ld = Acl @ L + L @ Acl.T
    Gd = s.A @ S + S @ s.A.T + s.process_noise + Ld
    parts = [constraints.state_terms(X, Xd, G, Gd)]
    if constraints.beta.shape[0]:
        parts.append(constraints.control_terms(u, K, L, Ld))
    marg, sig, dmarg, dsig = (np.concatenate([p[i] for p in parts], axis=1) for i in range(4))
    h = marg - c * sig
    cond = dmarg - c * dsig + lam * h
    cap = rsk = None
    if risk == "tight":
        cap = capacity(marg, sig, dmarg, dsig, lam, check)
        rsk = required_risk(marg, sig, dmarg, dsig, lam, check).sum(axis=1)
    Sp, Lp = kalman_update(s.C, s.R if R is SYSTEM_NOISE else R, S[-1], L[-1])
    return IntervalOutput(h, cond, cap, rsk, X[-1].copy(), Sp, Lp)


# --------------------------------------------------------------------------- certified
def _certifiable(quantiles, check="certified"):
    """``quantiles``, refused for the certified check when one is negative (a risk above 1/2,
    where a larger spread would help and the bound of the spread from above proves nothing)."""
    if check == "certified" and np.any(quantiles < 0):
        j = int(np.argmin(quantiles))
        raise ArgumentError(f"quantiles must be >= 0 (every risk at most 1/2) for the certified "
                            f"check; got c = {quantiles[j]:.4g} for constraint {j}.",
                            "quantiles")
    return quantiles


@dataclass(frozen=True)
class CertificationFlow:
    """How a belief model's belief evolves between the grid points of one interval.

    The mean and ``Σ`` follow the system (``tables``: ``Φ``, ``Ψ``, ``W`` on the grid). The
    covariance of the estimate's deviation from the nominal is written as ``Λ̃`` in a space of
    its own, with ``Λ̃(0) = J Λ Jᵀ`` and ``Λ̃' = F Λ̃ + Λ̃ Fᵀ``; a state normal ``α`` reads it as
    ``(R_s α)ᵀ Λ̃ (R_s α)``, a control face ``β`` (the feedback's spread) as
    ``(R_c β)ᵀ Λ̃ (R_c β)``. The continuous-time model has ``Λ̃ = Λ``, ``F = A − BK``,
    ``R_c = Kᵀ``; the discrete-time model's held feedback lives in ``[d; v]`` with
    ``F = [[A, B], [0, 0]]``, ``J = [I; −K_d]``.

    Attributes
    ----------
    tables : FlowTables
        The grid and the system's flow on it.
    F : ndarray, shape (k, k)
        Generator of ``Λ̃``.
    E : ndarray, shape (N, k, k)
        ``e^{F τ_j}`` on the grid.
    J : ndarray, shape (k, n)
        ``Λ̃(0) = J Λ Jᵀ``.
    Rs : ndarray, shape (k, n)
        Readout of a state normal.
    Rc : ndarray, shape (k, m)
        Readout of a control normal.
    """

    tables: FlowTables
    F: np.ndarray
    E: np.ndarray
    J: np.ndarray
    Rs: np.ndarray
    Rc: np.ndarray

    def belief(self, mean, Sigma, Lambda, u):
        """The belief on the grid from one at the interval's start under a constant control.

        Parameters
        ----------
        mean, Sigma, Lambda : array_like
            Belief at the interval's start.
        u : array_like, shape (m,)
            Nominal control.

        Returns
        -------
        X : ndarray, shape (N, n)
            Means.
        Sigma : ndarray, shape (N, n, n)
            Estimation covariances.
        Lt : ndarray, shape (N, k, k)
            ``Λ̃``.
        """
        x0, S0, L0, u = (np.asarray(v, dtype=float) for v in (mean, Sigma, Lambda, u))
        X, S, _ = self.tables.flow(x0, S0, np.zeros_like(S0), u)
        Lt = self.E @ (self.J @ L0 @ self.J.T) @ np.swapaxes(self.E, -1, -2)
        return X, S, Lt

    def spreads(self, Sigma, Lt):
        """The total covariance ``Γ = Σ + R_sᵀ Λ̃ R_s`` of the state and the covariance
        ``R_cᵀ Λ̃ R_c`` of the feedback's control, from :meth:`belief`.

        Returns
        -------
        Gamma : ndarray, shape (N, n, n)
        control : ndarray, shape (N, m, m)
        """
        return Sigma + self.Rs.T @ Lt @ self.Rs, self.Rc.T @ Lt @ self.Rc

    def constants(self, system):
        """The growth constants of the check: ``κ1`` and the growth of the fourth derivatives.

        ``κ1 = ∫₀^L e^{μ(Ā)τ} dτ`` over the sub-interval length ``L``, where
        ``μ(X) = λ_max((X + Xᵀ)/2)`` is the logarithmic norm (``|e^{Xτ}|₂ <= e^{μ(X)τ}``) and
        ``Ā = [[A, B], [0, 0]]`` generates the nominal ``[x̄; u]``, so that
        ``e^{Āτ}y₀ − y₀ = Ā ∫₀^τ e^{Ās} ds y₀`` moves by at most ``|Ā y₀| κ1``. A matrix
        ``M(τ) = e^{Xτ} M₀ e^{Xᵀτ}`` has ``‖M(τ)‖_F <= e^{2μ(X)τ}‖M₀‖_F``; ``growth[i]`` is the
        largest of that factor on sub-interval ``i`` for ``X = A`` (``Σ⁽⁴⁾``) and ``X = F``
        (``Λ̃⁽⁴⁾``), both fourth derivatives following such flows from the interval's start.

        Parameters
        ----------
        system : LinearSystem
            The system.

        Returns
        -------
        k1 : float
        growth : ndarray, shape (N − 1, 2)
        """
        n, m = system.n_states, system.n_controls
        Abar = np.zeros((n + m, n + m))
        Abar[:n, :n], Abar[:n, n:] = system.A, system.B
        taus = self.tables.taus
        step = float(taus[1] - taus[0])
        rates = 2 * np.array([_log_norm(system.A), _log_norm(self.F)])
        ends = np.exp(np.outer(taus, rates))                       # (N, 2)
        return _growth(_log_norm(Abar), step), np.maximum(ends[:-1], ends[1:])

    def fourth_derivatives(self, system, Sigma, Lt):
        """``‖Σ⁽⁴⁾‖_F`` and ``‖Λ̃⁽⁴⁾‖_F`` at the interval's start, from its ``Σ`` and ``Λ̃``
        (``Σ' = AΣ + ΣAᵀ + D`` then three more homogeneous Lyapunov steps; ``Λ̃`` four)."""
        A, F = system.A, self.F
        lyap = lambda X, M: X @ M + M @ X.T  # noqa: E731
        S4 = lyap(A, lyap(A, lyap(A, lyap(A, Sigma) + system.process_noise)))
        L4 = lyap(F, lyap(F, lyap(F, lyap(F, Lt))))
        return np.array([np.linalg.norm(S4), np.linalg.norm(L4)])


def _log_norm(X):
    """``μ₂(X) = λ_max((X + Xᵀ)/2)``."""
    return float(np.linalg.eigvalsh(0.5 * (X + X.T))[-1])


def _growth(rate, length):
    """``∫₀^L e^{rate τ} dτ``."""
    return length if abs(rate * length) < 1e-12 else float(np.expm1(rate * length) / rate)


@dataclass
class CertifiedOutput:
    """The certified lower bounds of one interval (arrays over its ``N − 1`` sub-intervals).

    Attributes
    ----------
    lower : ndarray, shape (N − 1, M)
        A lower bound of ``min h_j`` over each sub-interval (``h_j = αᵀx̄ − γ − c(δ_j)σ``, the
        half-space of the sub-interval's first point held fixed).
    risk : ndarray or None, shape (N − 1,)
        An upper bound of ``Σ_j Φ(−m_j/σ_j)`` over each sub-interval (``risk="tight"``).
    """

    lower: np.ndarray
    risk: np.ndarray | None


def certified_reference(system, flow, constraints, quantiles, mean, Sigma, Lambda, u,
                        risk="uniform"):
    """numpy version of the certified check of one interval (the proof is in docs/concepts).

    On each sub-interval ``[τ_i, τ_{i+1}]`` one half-space is held fixed (the one the
    constraint takes at the midpoint of the two end means), and with the margin
    ``m = αᵀx̄ − γ`` and the variance ``s = αᵀΓα``, ``h = m − c sqrt(s)`` is bounded from
    below by ``lower(m) − c sqrt(upper(s))`` (:func:`symgbt.barriers.certified_bounds`): each
    from the values at the two ends and a bound of a higher derivative over the sub-interval.
    ``m̈ = α̃ᵀĀ²y`` (``α̃ = [α; 0]``, ``y = [x̄; u]``) moves from its value at ``τ_i`` by at
    most ``|Ā³ᵀα̃| κ1 |y(τ_i)|``. ``s̈`` is known at both ends and its own second derivative,
    ``αᵀΣ⁽⁴⁾α + rᵀΛ̃⁽⁴⁾r``, is at most ``g_A ‖Σ⁽⁴⁾(0)‖_F |α|² + g_F ‖Λ̃⁽⁴⁾(0)‖_F |r|²`` in
    size on the sub-interval (``Σ'`` and ``Λ̃`` follow homogeneous Lyapunov flows, ``g`` their
    growth there; :meth:`CertificationFlow.constants`).

    Parameters
    ----------
    system : LinearSystem
        The system.
    flow : CertificationFlow
        The model's belief between grid points.
    constraints : Constraints
        The constraints.
    quantiles : array_like, shape (M,)
        ``c(δ_j)``.
    mean, Sigma, Lambda : array_like
        Belief at the interval's start.
    u : array_like, shape (m,)
        Nominal control.
    risk : {"uniform", "tight"}
        ``"tight"`` adds the bound of the total needed risk per sub-interval.

    Returns
    -------
    CertifiedOutput
    """
    A, B, D = system.A, system.B, system.process_noise
    tab = flow.tables
    L = float(tab.taus[1] - tab.taus[0])
    k1, growth = flow.constants(system)
    c = _certifiable(as_vector("quantiles", quantiles, size=constraints.n_constraints))
    u = np.asarray(u, dtype=float)
    X, S, Lt = flow.belief(mean, Sigma, Lambda, u)
    Xd = X @ A.T + B @ u
    Xdd = Xd @ A.T
    ynorm = np.sqrt(np.sum(X * X, axis=1) + u @ u)
    lyap = lambda F, M: F @ M + M @ F.T  # noqa: E731
    F = flow.F
    Sdd = lyap(A, A @ S + S @ A.T + D)
    Ltdd = lyap(F, lyap(F, Lt))
    fourth = growth * flow.fourth_derivatives(system, S[0], Lt[0])         # (N-1, 2)
    A3 = A @ A @ A
    M3 = np.vstack([A3.T, (A @ A @ B).T])                        # Ā³ᵀ [α; 0] = M3 α
    # state constraints: the half-space of each sub-interval's first point
    alpha, gamma, inside, im = constraints.state_halfspaces(0.5 * (X[:-1] + X[1:]))
    r = alpha @ flow.Rs.T                                                  # (N-1, Ms, k)

    def quad(v, M):       # vᵀ M v for v (N-1, K, dim) and M (N-1, dim, dim)
        return np.einsum("Nkd,Nde,Nke->Nk", v, M, v)

    def spread(v, w, Ms, Ml, shift):
        """``vᵀ Ms v + wᵀ Ml w`` at grid points ``i + shift`` for the normals of
        sub-interval ``i``."""
        i = slice(shift, len(X) - 1 + shift)
        return quad(v, Ms[i]) + quad(w, Ml[i])

    ma = np.einsum("Nkn,Nn->Nk", alpha, X[:-1]) - gamma
    mb = np.einsum("Nkn,Nn->Nk", alpha, X[1:]) - gamma
    mdd = np.einsum("Nkn,Nn->Nk", alpha, Xdd[:-1])
    var_m = np.linalg.norm(alpha @ M3.T, axis=-1) * k1 * ynorm[:-1, None]
    s4 = (fourth[:, :1] * np.sum(alpha * alpha, axis=-1)
          + fourth[:, 1:] * np.sum(r * r, axis=-1))
    state = certified_bounds(ma, mb, mdd + var_m, spread(alpha, r, S, Lt, 0),
                             spread(alpha, r, S, Lt, 1), spread(alpha, r, Sdd, Ltdd, 0),
                             spread(alpha, r, Sdd, Ltdd, 1), 0.0, s4,
                             c[: constraints.n_state], L)
    lo_x = np.where(inside, im, state[0])
    # control faces: a constant margin and the feedback's spread
    beta, eta = constraints.beta, constraints.eta
    N1 = len(X) - 1
    if beta.shape[0]:
        rc = np.broadcast_to(beta @ flow.Rc.T, (N1, beta.shape[0], flow.F.shape[0]))
        mu = np.broadcast_to(beta @ u - eta, (N1, beta.shape[0]))
        ctrl = certified_bounds(mu, mu, 0.0, quad(rc, Lt[:-1]), quad(rc, Lt[1:]),
                                quad(rc, Ltdd[:-1]), quad(rc, Ltdd[1:]), 0.0,
                                fourth[:, 1:] * np.sum(rc * rc, axis=-1),
                                c[constraints.n_state:], L)
        lo_u = ctrl[0]
    else:
        lo_u = np.zeros((N1, 0))
    lower = np.concatenate([lo_x, lo_u], axis=1)
    total = None
    if risk == "tight":
        cap = np.concatenate([np.where(inside, -BIG, state[1]),
                              ctrl[1] if beta.shape[0] else np.zeros((N1, 0))], axis=1)
        total = quantile_risk(cap).sum(axis=1)
    return CertifiedOutput(lower, total)
