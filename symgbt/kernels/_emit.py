"""The symbolic interval kernels: input layouts (sparsity patterns and values) and the CasADi
SX expressions of the LTI kernel (barrier values and conditions at every grid point, the
Kalman jump at the end, the certified bounds) and of the linearised kernel of a nonlinear
system (RK4 on the grid of the linearised belief).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..barriers import (
    BIG,
    barrier_functions,
    capacity,
    certified_bounds,
)
from ..dynamics import (
    belief_rhs,
    kalman_jump,
    linearised_step,
)
from ..errors import ArgumentError
from ._compile import signature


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
    """The cache key of an LTI interval kernel (:func:`signature` of its structure)."""
    return signature({
        "n": dyn.system.n_states,
        "m": dyn.system.n_controls,
        "p": dyn.system.n_outputs,
        "position": list(cons.position),
        "polys": [int(H.shape[0]) for H, _ in cons.polytopes],
        "risk": risk,
        "check": check,
        "grid": N,
        "inputs": [
            [name, sp.size1(), sp.size2(), sp.get_triplet()[0], sp.get_triplet()[1]]
            for name, sp in zip(layout.names, layout.sparsity)
        ],
    })


# --------------------------------------------------------------------------- symbolic
def _box_separation(p, lo, hi):
    """The half-space through the Euclidean closest point of the box ``[lo, hi]`` to the
    position ``p``: its unit normal, its offset, whether ``p`` is outside (else no
    half-space separates) and the largest face margin ``<= 0`` inside."""
    q = ca.fmin(ca.fmax(p, lo), hi)
    dv = p - q
    d2 = ca.dot(dv, dv)
    outside = d2 > 1e-24
    a_out = dv / ca.sqrt(ca.if_else(outside, d2, 1))
    return a_out, ca.dot(a_out, q), outside, ca.fmax(ca.mmax(p - hi), ca.mmax(lo - p))


def _largest_face(Hs, gs, p, n_faces):
    """The face ``(Hⱼ, gⱼ)`` of a polytope of largest margin ``Hⱼᵀp − gⱼ`` at ``p``."""
    return _select([(Hs[:, j], gs[j]) for j in range(n_faces)],
                   [ca.dot(Hs[:, j], p) - gs[j] for j in range(n_faces)])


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
        a_out, offset, outside, inside = _box_separation(p, sym["box_lo"][:, i],
                                                         sym["box_hi"][:, i])
        terms = state_fn(x, S, L, bd, lift(a_out), offset)
        emit(tuple(ca.if_else(outside, t, z) for t, z in zip(terms, (inside, 0, 0, 0))))
    # 2. general polytopes: the face of largest margin.
    for i, (H, _) in enumerate(cons.polytopes):
        a_ws, gam = _largest_face(sym[f"poly_H{i}"], sym[f"poly_g{i}"], p, H.shape[0])
        emit(state_fn(x, S, L, bd, lift(a_ws), gam))
    # 3. state half-spaces.
    for i in range(cons.alpha.shape[0]):
        emit(state_fn(x, S, L, bd, sym["alpha"][:, i], sym["gamma"][i]))
    # 4. control faces.
    for i in range(cons.beta.shape[0]):
        emit(ctrl_fn(x, S, L, bd, u, K, sym["beta"][:, i], sym["eta"][i]))
    return hs, gs, rs


def _mirrored(M):
    """The symmetric matrix of ``M``'s upper triangle (the lower one's expressions unused,
    so the generated code never computes them)."""
    n = M.shape[0]
    out = ca.SX(n, n)
    for i in range(n):
        for j in range(i, n):
            out[i, j] = M[i, j]
            if j > i:
                out[j, i] = M[i, j]
    return out


def _build_functions(dyn, cons, layout, risk, check, name):
    sym = {nm: ca.SX.sym(nm, sp) for nm, sp in zip(layout.names, layout.sparsity)}
    x0, S0, L0, u = sym["x0"], sym["S0"], sym["L0"], sym["u"]
    A, B, D, K = sym["A"], sym["B"], sym["D"], sym["K"]
    Phi, Psi, W, Pcl = sym["Phi"], sym["Psi"], sym["W"], sym["Phi_cl"]
    c, lam = sym["c"], sym["lam"]
    S0s = 0.5 * (S0 + S0.T)
    L0s = 0.5 * (L0 + L0.T)

    # Belief at the grid point and its time derivative (Theorem 1); the covariances and
    # their rates are symmetric, so each is its upper triangle mirrored (half the work).
    x = ca.mtimes(Phi, x0) + ca.mtimes(Psi, u)
    S = _mirrored(ca.mtimes(ca.mtimes(Phi, S0s), Phi.T) + W)
    L = _mirrored(ca.mtimes(ca.mtimes(Pcl, L0s), Pcl.T))
    xd, Sd, Ld = belief_rhs(A, B, D, K, x, S, L, u)
    Sd, Ld = _mirrored(Sd), _mirrored(Ld)
    # The barrier terms and their rates along ḃ (one symbolic derivative, barriers.py).
    bd = ca.vertcat(xd, ca.vec(Sd), ca.vec(Ld))
    hs, gs, rs = _constraint_outputs(sym, cons, x, S, L, bd, u, K, c, lam, risk, check)

    outs = [ca.vertcat(*hs), ca.vertcat(*gs)]
    out_names = ["h", "cond"]
    if risk == "tight":
        r = ca.vertcat(*rs)
        outs += [r, ca.sum1(0.5 * (1 - ca.erf(r / np.sqrt(2.0))))]
        out_names += ["cap", "risk"]
    # how many of the grid point's h and ḣ + λh are not >= 0 (NaN included): comparisons,
    # inline in the C where a min would call libm's fmin for every value
    outs.append(ca.sum1(ca.logic_not(ca.vertcat(outs[0], outs[1]) >= 0)))
    out_names.append("bad")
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
        violations = ca.sum2(ca.sum1(ca.logic_not(grid[0] >= 0)))
    else:
        *grid, bad = point.map(N, layout.shared, [False] * point.n_out())(*args)
        violations = ca.sum2(bad)
    last = {nm: a[nm][:, (N - 1) * w:N * w] for nm, w in
            (("Phi", n), ("Psi", m), ("W", n), ("Phi_cl", n))}
    end = jump(a["x0"], a["S0"], a["L0"], a["u"], last["Phi"], last["Psi"], last["W"],
               last["Phi_cl"], a["C"], a["R"], a["meas"])
    if check == "certified":
        names = ["lower"] + (["cap", "risk"] if risk == "tight" else [])
    else:
        names = ["h", "cond"] + (["cap", "risk"] if risk == "tight" else [])
    # with the count of barrier values that fail: a verdict without a numpy reduction
    return ca.Function(name, args, [*grid, *end, violations], layout.names,
                       names + ["x", "Sigma", "Lambda", "violations"])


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
        a_out, offset, outside, inside = _box_separation(p, sym["box_lo"][:, i],
                                                         sym["box_hi"][:, i])
        low, cap = state(lift(a_out), offset, k)
        lows.append(ca.if_else(outside, low, inside))
        caps.append(ca.if_else(outside, cap, -BIG))
        k += 1
    for i, (H, _) in enumerate(cons.polytopes):
        a_ws, gam = _largest_face(sym[f"poly_H{i}"], sym[f"poly_g{i}"], p, H.shape[0])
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


def _certifiable(quantiles, check="certified"):
    """``quantiles``, refused for the certified check when one is negative (a risk above 1/2,
    where a larger spread would help and the bound of the spread from above proves nothing)."""
    if check == "certified" and np.any(quantiles < 0):
        j = int(np.argmin(quantiles))
        raise ArgumentError(f"quantiles must be >= 0 (every risk at most 1/2) for the certified "
                            f"check; got c = {quantiles[j]:.4g} for constraint {j}.",
                            "quantiles")
    return quantiles


