"""The convex programs of refinement: the affine belief's linear constraints on the controls
(state and control faces at every check point, the barrier condition, the goal's faces),
the chords of ``c(δ)`` for optimal risks, the trust region, assembled once per plan length
as sparse matrices and solved by Clarabel in conic form; and the maps of shortcut windows."""

from __future__ import annotations

import math

import numpy as np

from .._linalg import SparseRows
from ..barriers import quantile_risk, risk_quantile

#: Safety margin on every linear constraint, in the units of h.
_MARGIN = 1e-6
#: Breakpoints of the chord interpolant of c(δ) per halving of δ.
_PIECES_PER_OCTAVE = 1


def _chords(p_safe, n_constraints):
    """Chords of ``c(δ)`` on a geometric grid of ``δ`` from ``P_safe/(100 M)`` to
    ``min(P_safe, 1/2)`` that has ``P_safe/M`` (the uniform risk) as a breakpoint."""
    top = min(p_safe, 0.5)
    uniform = p_safe / n_constraints
    lo = uniform / 100.0
    below = int(math.ceil(math.log2(uniform / lo) * _PIECES_PER_OCTAVE))
    above = max(1, int(math.ceil(math.log2(top / uniform) * _PIECES_PER_OCTAVE)))
    pts = np.unique(np.concatenate([uniform * 2.0 ** (-np.arange(below, 0, -1)
                                                      / _PIECES_PER_OCTAVE),
                                    np.geomspace(uniform, top, above + 1)]))
    c = risk_quantile(pts)
    slope = np.diff(c) / np.diff(pts)
    return pts, c[:-1] - slope * pts[:-1], slope


def _uniform_risks(problem, k):
    """The problem's uniform risks, (k, M): where variable risks start."""
    M = problem.n_constraints
    return np.full((k, M), problem.constraint_budget / M)


class _WindowMaps:
    """The controls of a window of ``l`` intervals that take the mean from ``x_a`` to
    ``x_b`` with the least ``Σ |p_{s+1} − p_s|²`` over its dense positions: ``w = M_a x_a +
    M_b x_b``, from the KKT system of that equality-constrained least-squares problem, and
    the window's dense positions ``P = T_x x_a + T_w w`` (to price a window without
    re-propagating the plan). The position maps are built once for the longest window;
    a shorter one is its leading block."""

    def __init__(self, ab, pos, longest):
        Phi, Psi = ab.Phi[0], ab.Psi[0]                              # the same every interval
        n, m = Psi.shape
        Px, Pu = ab.dense_Phi[0][:, pos], ab.dense_Psi[0][:, pos]    # (S, d, n), (S, d, m)
        S, d = Px.shape[0], len(pos)
        F, E = np.eye(n), np.zeros((n, longest * m))
        Tx = np.empty((longest, S, d, n))
        Tw = np.zeros((longest, S, d, longest * m))
        self.F, self.E = [F], [E[:, :0]]
        for i in range(longest):
            Tx[i] = Px @ F
            Tw[i] = Px @ E
            Tw[i][:, :, i * m:(i + 1) * m] += Pu
            F = Phi @ F
            E = Phi @ E
            E[:, i * m:(i + 1) * m] += Psi
            self.F.append(F)
            self.E.append(E[:, :(i + 1) * m].copy())
        self.Tx, self.Tw, self.S, self.d, self.n, self.m = Tx, Tw, S, d, n, m
        self._maps = {}

    def positions(self, length):
        """``T_x``, ``T_w`` of a window: (l S d, n) and (l S d, l m)."""
        rows = length * self.S * self.d
        return (self.Tx[:length].reshape(rows, self.n),
                self.Tw[:length, :, :, :length * self.m].reshape(rows, length * self.m))

    def __call__(self, length):
        if not self._maps:
            self._build()
        return self._maps[length]

    def _build(self):
        """Every window length at once: the normal equations of the steps accumulate over
        the rows of the longest window (a shorter window's rows are its leading ones)."""
        longest = self.Tx.shape[0]
        Tx, Tw = self.positions(longest)
        d, n, m, S = self.d, self.n, self.m, self.S
        Gx, Gw = Tx[d:] - Tx[:-d], Tw[d:] - Tw[:-d]                 # the steps
        q = longest * m
        H, Hx = np.zeros((q, q)), np.zeros((q, n))
        done = 0
        for length in range(1, longest + 1):
            rows = (length * S - 1) * d                             # its steps
            g, gx = Gw[done:rows], Gx[done:rows]
            H += g.T @ g
            Hx += g.T @ gx
            done = rows
            if length < 2:
                continue
            ql = length * m
            E, F = self.E[length], self.F[length]
            K = np.zeros((ql + n, ql + n))
            K[:ql, :ql] = 2.0 * H[:ql, :ql]
            K[:ql, ql:], K[ql:, :ql] = E.T, E
            rhs = np.hstack([np.vstack([-2.0 * Hx[:ql], -F]),
                             np.vstack([np.zeros((ql, n)), np.eye(n)])])
            try:
                sol = np.linalg.solve(K, rhs)[:ql]
            except np.linalg.LinAlgError:
                sol = np.linalg.lstsq(K, rhs, rcond=None)[0][:ql]
            Txl, Twl = self.positions(length)
            self._maps[length] = (sol[:, :n], sol[:, n:], Txl, Twl)


class _Program:
    """The convex program of one plan length (sparse matrices, solved by Clarabel).

    The variable vector holds the interval means ``X`` (k+1, n), the controls ``U`` (k, m) and,
    with variable risks, for every (interval, constraint) pair in play (every control face,
    the state constraints with a row in the program) its risk ``δ`` and an upper bound
    ``C >= ĉ(δ)`` of its quantile; the other pairs keep their current risk. What does not
    change with the iterate (dynamics, objective, a fixed allocation's control faces) is
    assembled once; the state constraints enter when near activity (``h`` or ``ḣ + λh``
    below a threshold at the current iterate), and rows that the solution breaks are added
    and the program solved again (constraint generation), so the program stays small.
    """

    def __init__(self, refiner, ab, optimal):
        p = refiner.problem
        cons = p.constraints
        self.cons, self.ab, self.problem = cons, ab, p
        s = p.system
        n, m, k = s.n_states, s.n_controls, ab.n_intervals
        P = ab.Phi_j.shape[1]
        self.k, self.P, self.n, self.m = k, P, n, m
        self.optimal = optimal
        self.energy = refiner.objective == "energy"
        self.barrier = ab.rate is not None
        self.lam = lam = ab.rate if self.barrier else 0.0
        self.M, self.Ms = cons.n_constraints, cons.n_state
        ulo, uhi = p.control_bounds.bounding_box()
        self.max_radius = float(np.max(uhi - ulo))
        self.initial_radius = 0.25 * self.max_radius
        # rows nearer activity than the distance the mean moves in one interval at the
        # initial trust radius enter the program; constraint generation adds the rest
        self.threshold = self.initial_radius * s.dt
        self.oU = (k + 1) * n
        self.oD = self.oU + k * m
        # maps of the check points (interval, point): the mean, and x' + λx (barrier
        # condition)
        self.Sx, self.Su, self.s0 = ab.Phi_j, ab.Psi_j, ab.offset_j
        if self.barrier:
            self.Vx, self.Vu = ab.rate_x + lam * ab.Phi_j, ab.rate_u + lam * ab.Psi_j
            self.v0 = ab.rate_offset + lam * ab.offset_j
        self.G = np.concatenate([ab.Gamma[:, j] for j in range(P)])       # row j k + i
        self.Gd = (np.concatenate([ab.Gamma_rate[:, j] for j in range(P)]) if self.barrier
                   else None)
        beta = cons.beta
        self.sig_u = _spread(beta, ab.control_cov)                          # (k, Pc, F)
        self.dsig_u = (_spread_rate(beta, ab.control_cov, ab.control_rate, self.sig_u)
                       if self.barrier else None)
        self.ucols = self.oU + np.arange(k)[:, None] * m + np.arange(m)    # (k, m)
        if optimal:
            self.pts, self.chord_a, self.chord_b = _chords(p.constraint_budget, self.M)
        self.eq, self.fixed = self._equalities(), self._fixed_controls()
        self._objective_data()
        self.pos = list(cons.position)
        if p.task.final_region is not None:
            self.goal_H, self.goal_g = p.task.final_region.unit_faces
            Gp = ab.Gamma_end[np.ix_(self.pos, self.pos)]
            self.goal_sig = np.sqrt(np.einsum("fi,ij,fj->f", self.goal_H, Gp, self.goal_H))

    # ---------------------------------------------------------------- fixed parts
    def _equalities(self):
        """``X_0 = start``, ``X_{i+1} − Φ_i X_i − Ψ_i U_i = φ_i``."""
        ab, n, m, k = self.ab, self.n, self.m, self.k
        eq = SparseRows()
        eq.add(np.arange(n)[:, None], np.ones((n, 1)), ab.start)
        i = np.arange(k)
        for r in range(n):
            cols = np.concatenate([((i + 1) * n + r)[:, None], i[:, None] * n + np.arange(n),
                                   self.oU + i[:, None] * m + np.arange(m)], axis=1)
            vals = np.concatenate([np.ones((k, 1)), -ab.Phi[:, r], -ab.Psi[:, r]], axis=1)
            eq.add(cols, vals, ab.offset[:, r])
        return eq

    def _fixed_controls(self):
        """With the problem's risks, the control faces are bounds on each ``βᵀu_i``:
        ``η + cσ_u`` and ``η + c(σ_u + σ̇_u/λ)`` (barrier condition) at every check point."""
        rows = SparseRows()
        if self.optimal:
            return rows
        cons, p, k = self.cons, self.problem, self.k
        c = p.quantiles[self.Ms:]
        need = cons.eta + c * self.sig_u.max(axis=1)
        if self.barrier:
            need = np.maximum(need, cons.eta + c * (self.sig_u
                                                    + self.dsig_u / self.lam).max(axis=1))
        for f in range(cons.beta.shape[0]):
            rows.add(self.ucols, np.tile(cons.beta[f], (k, 1)), need[:, f] + _MARGIN)
        return rows

    def _objective_data(self):
        """The path segments on the dense grid as one sparse affine map of ``[X; U]``
        (:attr:`seg` and :attr:`seg_offset`)."""
        from scipy.sparse import csr_matrix

        ab = self.ab
        n, m, k, pos = self.n, self.m, self.k, list(self.cons.position)
        d = len(pos)
        rows, cols, vals, offsets = [], [], [], []
        r0 = 0
        for i in range(k):
            if ab.straight:                              # straight segments: |Ψ_pos u_i|
                blocks = [(ab.Psi[i][pos], None, ab.offset[i][pos])]
            else:
                Px, Pu = ab.dense_Phi[i][:, pos], ab.dense_Psi[i][:, pos]
                c = ab.dense_offset[i][:, pos]
                blocks = [(Pu[j + 1] - Pu[j], Px[j + 1] - Px[j], c[j + 1] - c[j])
                          for j in range(len(Px) - 1)]
            for Mu, Mx, c in blocks:
                for a in range(d):
                    if Mx is not None:
                        rows.append(np.full(n, r0 + a))
                        cols.append(i * n + np.arange(n))
                        vals.append(Mx[a])
                    rows.append(np.full(m, r0 + a))
                    cols.append(self.oU + i * m + np.arange(m))
                    vals.append(Mu[a])
                offsets.append(c)
                r0 += d
        self.seg = csr_matrix((np.concatenate(vals), (np.concatenate(rows),
                                                      np.concatenate(cols))),
                              shape=(r0, self.oD))
        self.seg_offset = np.concatenate(offsets) if offsets else np.zeros(0)
        self.n_seg, self.d = r0 // d, d

    # ---------------------------------------------------------------- per program
    def interval_costs(self, U):
        """The objective of each interval at ``U`` (k,): its path length on the dense grid
        (the segments of :attr:`seg` are in interval order) or its energy."""
        if self.energy:
            return np.sum(U * U, axis=1) * self.problem.system.dt
        v = np.concatenate([self.ab.means(U).ravel(), U.ravel()])
        seg = (self.seg @ v + self.seg_offset).reshape(self.k, -1, self.d)
        return np.sum(np.sqrt(np.sum(seg * seg, axis=2)), axis=1)

    def cost(self, U):
        """The objective at ``U``: the path length on the dense grid or the energy."""
        return float(np.sum(self.interval_costs(U)))

    def _points(self, U):
        """The means at the interval starts and at every check point (row ``j k + i``)."""
        X = self.ab.means(U)
        return X, self.ab.points(X, U)

    def _linearise(self, U, alloc):
        """Half-spaces and spreads of every (check point, state constraint) at the current
        controls, with ``h`` and ``ḣ + λh`` there."""
        cons, P = self.cons, self.P
        X, Z = self._points(U)
        alpha, gamma, inside, _ = cons.state_halfspaces(Z)
        if np.any(inside):
            return None
        sig = np.sqrt(np.maximum(np.einsum("Nja,Nab,Njb->Nj", alpha, self.G, alpha), 0.0))
        if alloc is not None:
            c = np.tile(risk_quantile(np.clip(alloc[:, : self.Ms], 1e-300, 0.5)), (P, 1))
        else:
            c = np.broadcast_to(self.problem.quantiles[: self.Ms], sig.shape)
        lin = dict(alpha=alpha, gamma=gamma, sig=sig, X=X, c=c)
        margin = np.einsum("Nja,Na->Nj", alpha, Z) - gamma
        lin["h"] = margin - c * sig
        if self.barrier:
            xd = self.ab.point_rates(X, U)
            lin["dsig"] = _rate(np.einsum("Nja,Nab,Njb->Nj", alpha, self.Gd, alpha), sig)
            lin["cond"] = (np.einsum("Nja,Na->Nj", alpha, xd) - c * lin["dsig"]
                           + self.lam * lin["h"])
        return lin

    def _layout(self, sel_h, sel_c):
        """Columns of ``δ`` and ``C`` of the pairs in play (−1 for the others) and the size
        of the variable vector."""
        k, M, Ms = self.k, self.M, self.Ms
        if not self.optimal:
            return None, None, self.oD
        play = np.zeros((k, M), dtype=bool)
        play[:, Ms:] = True
        rows = (sel_h | sel_c).reshape(self.P, k, Ms).any(axis=0)
        play[:, :Ms] = rows
        na = int(play.sum())
        colD = np.full((k, M), -1)
        colC = np.full((k, M), -1)
        colD[play] = self.oD + np.arange(na)
        colC[play] = self.oD + na + np.arange(na)
        return colD, colC, self.oD + 2 * na

    def _state_rows(self, lin, sel_h, sel_c, alloc, colD, colC):
        """The rows of the selected (check point, state constraint) pairs."""
        rows = SparseRows()
        k, n, m = self.k, self.n, self.m
        alpha, gamma, sig = lin["alpha"], lin["gamma"], lin["sig"]
        for kind, sel in (("h", sel_h), ("cond", sel_c)):
            N, j = np.nonzero(sel)
            if len(N) == 0:
                continue
            pt, itv = N // k, N % k
            a = alpha[N, j]
            Mx, Mu, M0 = ((self.Sx, self.Su, self.s0) if kind == "h"
                          else (self.Vx, self.Vu, self.v0))
            cols = [itv[:, None] * n + np.arange(n), self.oU + itv[:, None] * m + np.arange(m)]
            vals = [np.einsum("Ra,Rab->Rb", a, Mx[itv, pt]),
                    np.einsum("Ra,Rab->Rb", a, Mu[itv, pt])]
            off = ((gamma[N, j] if kind == "h" else self.lam * gamma[N, j])
                   - np.einsum("Ra,Ra->R", a, M0[itv, pt]))
            spread = sig[N, j] if kind == "h" else lin["dsig"][N, j] + self.lam * sig[N, j]
            c = lin["c"][N, j]
            if colC is None:
                rows.add(np.concatenate(cols, 1), np.concatenate(vals, 1),
                         off + c * spread + _MARGIN)
                continue
            # variable risk: −spread⁺ C (C >= c(δ)) and, for a negative spread, the tangent
            # of c at the current risk from below: c(δ) >= c0 + c'(δ0)(δ − δ0)
            cC, cD = colC[itv, j], colD[itv, j]
            pos, neg = np.maximum(spread, 0.0), np.maximum(-spread, 0.0)
            slope = _quantile_slope(c)
            d0 = alloc[itv, j]
            cols += [cC[:, None], cD[:, None]]
            vals += [-pos[:, None], (neg * slope)[:, None]]
            rows.add(np.concatenate(cols, 1), np.concatenate(vals, 1),
                     off - neg * (c - slope * d0) + _MARGIN)
        return rows

    def _risk_rows(self, alloc, colD, colC):
        """With variable risks: the chords ``C >= a + b δ``, the range of ``δ``, the total
        ``Σ_j δ_ij <= P_safe`` of every interval, and the control faces with their condition."""
        rows = SparseRows()
        k, Ms, p = self.k, self.Ms, self.problem
        play = colD >= 0
        D, C = colD[play], colC[play]
        na = len(D)
        for a_l, b_l in zip(self.chord_a, self.chord_b):
            rows.add(np.stack([C, D], 1), np.tile([1.0, -b_l], (na, 1)), np.full(na, a_l))
        rows.add(D[:, None], np.ones((na, 1)), np.full(na, self.pts[0]))
        rows.add(D[:, None], -np.ones((na, 1)), np.full(na, -self.pts[-1]))
        fixed = np.where(play, 0.0, alloc).sum(axis=1)
        width = play.sum(axis=1).max()
        cols = np.full((k, width), colD[play][0])
        vals = np.zeros((k, width))
        for i in range(k):
            cols[i, : play[i].sum()] = colD[i, play[i]]
            vals[i, : play[i].sum()] = -1.0
        rows.add(cols, vals, -(p.constraint_budget - fixed))
        beta, eta = self.cons.beta, self.cons.eta
        for f in range(beta.shape[0]):
            cC, cD = colC[:, Ms + f], colD[:, Ms + f]
            B = np.tile(beta[f], (k, 1))
            d0 = alloc[:, Ms + f]
            c0 = risk_quantile(np.clip(d0, 1e-300, 0.5))
            slope = _quantile_slope(c0)
            for g in range(self.sig_u.shape[1]):            # βᵀu − σ_u C >= η
                rows.add(np.concatenate([self.ucols, cC[:, None]], 1),
                         np.concatenate([B, -self.sig_u[:, g, f, None]], 1),
                         eta[f] + _MARGIN * np.ones(k))
                if self.barrier:                            # λ(βᵀu − η) − spread c >= 0
                    sp = self.dsig_u[:, g, f] + self.lam * self.sig_u[:, g, f]
                    pos, neg = np.maximum(sp, 0.0), np.maximum(-sp, 0.0)
                    rows.add(np.concatenate([self.ucols, cC[:, None], cD[:, None]], 1),
                             np.concatenate([self.lam * B, -pos[:, None],
                                             (neg * slope)[:, None]], 1),
                             self.lam * eta[f] - neg * (c0 - slope * d0) + _MARGIN)
        return rows

    def _goal_rows(self, X):
        """The goal faces at the end: the input's face risks, the rest of P_safe shared
        equally (the Boole sum of the goal test stays at most P_safe); none for a task that
        asks for no final region (its own check of every candidate decides)."""
        p, n = self.problem, self.n
        if p.task.final_region is None:
            return SparseRows()
        end = X[-1, self.pos]
        with np.errstate(divide="ignore"):
            r = quantile_risk((self.goal_g - self.goal_H @ end) / self.goal_sig)
        slack = p.p_safe - r.sum()
        if slack < 0:
            return None
        d = np.clip(r + slack / len(r), 1e-300, 1 - 1e-16)
        rows = SparseRows()
        cols = np.tile(self.k * n + np.array(self.pos), (len(r), 1))
        rows.add(cols, -self.goal_H, -(self.goal_g - risk_quantile(d) * self.goal_sig))
        return rows

    def solve(self, U, alloc, radius, rounds=4):
        """One program around ``U`` (risks ``alloc`` when variable): ``(controls,
        allocation, predicted cost)``, or None when it has no solution."""
        lin = self._linearise(U, alloc)
        if lin is None:
            return None
        goal = self._goal_rows(lin["X"])
        if goal is None:
            return None
        thr = self.threshold
        sel_h = lin["h"] <= thr
        sel_c = (lin["cond"] <= self.lam * thr) if self.barrier else np.zeros_like(sel_h)
        k, m = self.k, self.m
        box = SparseRows()                                      # the trust region |U − U0| <= r
        ucol = (self.oU + np.arange(k * m))[:, None]
        u0 = np.asarray(U, float).ravel()
        box.add(ucol, -np.ones((k * m, 1)), -(u0 + radius))
        box.add(ucol, np.ones((k * m, 1)), u0 - radius)
        for _ in range(rounds):
            colD, colC, size = self._layout(sel_h, sel_c)
            parts = [self.fixed, goal, box,
                     self._state_rows(lin, sel_h, sel_c, alloc, colD, colC)]
            if self.optimal:
                parts.append(self._risk_rows(alloc, colD, colC))
            x = self._conic(self.eq.matrix(size),
                            [r.matrix(size) for r in parts if r.n], size)
            if x is None:
                return None
            newU = x[self.oU:self.oD].reshape(k, m)
            C = None
            if self.optimal:
                C = np.where(colC >= 0, x[np.maximum(colC, 0)],
                             risk_quantile(np.clip(alloc, 1e-300, 0.5)))
            viol_h, viol_c = self._violations(lin, newU, C)
            add_h, add_c = viol_h & ~sel_h, viol_c & ~sel_c
            if not (add_h.any() or add_c.any()):
                break
            sel_h, sel_c = sel_h | add_h, sel_c | add_c
        else:
            return None
        new_alloc = None
        if self.optimal:
            new_alloc = np.where(colD >= 0, np.clip(x[np.maximum(colD, 0)], self.pts[0], 0.5),
                                 alloc)
        return newU, new_alloc, self.cost(newU)

    def _violations(self, lin, U, C):
        """Which (check point, state constraint) rows the new controls break, the
        half-spaces of the current iterate held (the program's own constraints)."""
        P = self.P
        X, Z = self._points(U)
        alpha, gamma, sig = lin["alpha"], lin["gamma"], lin["sig"]
        c = lin["c"] if C is None else np.tile(C[:, : self.Ms], (P, 1))
        margin = np.einsum("Nja,Na->Nj", alpha, Z) - gamma
        bad_h = margin - c * sig < 0
        if not self.barrier:
            return bad_h, np.zeros_like(bad_h)
        xd = self.ab.point_rates(X, U)
        cond = (np.einsum("Nja,Na->Nj", alpha, xd) + self.lam * margin
                - c * (lin["dsig"] + self.lam * sig))
        return bad_h, cond < 0

    def _conic(self, equalities, inequalities, size):
        """Solve ``min objective  s.t.  equalities, inequalities (a·v >= b)`` with Clarabel in
        conic form ``A x + s = b``: the zero cone, the non-negative cone and, for the length,
        one second-order cone ``(t_s, seg_s v + c_s)`` per path segment (``min Σ t_s``). The
        solution ``v`` or None."""
        import clarabel
        from scipy.sparse import coo_matrix, csc_matrix, vstack

        Aeq, beq = equalities
        Ain = vstack([a for a, _ in inequalities])
        b_in = np.concatenate([b for _, b in inequalities])
        cones = [clarabel.ZeroConeT(Aeq.shape[0]), clarabel.NonnegativeConeT(Ain.shape[0])]
        if self.energy:
            u = np.arange(self.oU, self.oD)
            P = csc_matrix((np.full(len(u), 2.0 * self.problem.system.dt), (u, u)),
                           shape=(size, size))
            q = np.zeros(size)
            A = vstack([Aeq, -Ain])
            b = np.concatenate([beq, -b_in])
        else:
            nt, d = self.n_seg, self.d
            P = csc_matrix((size + nt, size + nt))
            q = np.concatenate([np.zeros(size), np.ones(nt)])
            sc = coo_matrix(self.seg)            # row s d + a -> cone row s (d + 1) + 1 + a
            row = sc.row // d * (d + 1) + 1 + sc.row % d
            cone_rows = coo_matrix(
                (np.concatenate([-sc.data, -np.ones(nt)]),
                 (np.concatenate([row, np.arange(nt) * (d + 1)]),
                  np.concatenate([sc.col, size + np.arange(nt)]))),
                shape=(nt * (d + 1), size + nt))
            A = vstack([_pad(Aeq, size + nt), _pad(-Ain, size + nt), cone_rows])
            b_cone = np.zeros((nt, d + 1))
            b_cone[:, 1:] = self.seg_offset.reshape(nt, d)
            b = np.concatenate([beq, -b_in, b_cone.ravel()])
            cones += [clarabel.SecondOrderConeT(d + 1)] * nt
        settings = clarabel.DefaultSettings()
        settings.verbose = False
        # the model's check decides what is kept: the solver need not be more accurate than
        # the margin of the rows (measured: a third less time, the same refined costs)
        settings.tol_gap_abs = settings.tol_gap_rel = 1e-6
        settings.tol_feas = 1e-7
        sol = clarabel.DefaultSolver(P, q, csc_matrix(A), b, cones, settings).solve()
        if sol.status not in (clarabel.SolverStatus.Solved, clarabel.SolverStatus.AlmostSolved):
            return None
        return np.asarray(sol.x[:size], float)


def _pad(M, width):
    """``M`` with zero columns appended up to ``width``."""
    from scipy.sparse import coo_matrix

    c = M.tocoo()
    return coo_matrix((c.data, (c.row, c.col)), shape=(M.shape[0], width))


def _quantile_slope(c):
    """``dc/dδ = −1/φ(c)`` at ``c = c(δ)``."""
    return -np.sqrt(2 * np.pi) * np.exp(0.5 * np.asarray(c) ** 2)


def _spread(beta, cov):
    """``sqrt(βᵀ M β)`` for every face and matrix: (k, P, F) from (k, P, m, m)."""
    return np.sqrt(np.maximum(np.einsum("fa,kpab,fb->kpf", beta, cov, beta), 0.0))


def _spread_rate(beta, cov, rate, sig):
    """The time derivative of :func:`_spread` from the matrices' rates."""
    return _rate(np.einsum("fa,kpab,fb->kpf", beta, rate, beta), sig)


def _rate(var_rate, sig):
    """``d sqrt(s)/dt = ṡ / (2 sqrt(s))``, taken as 0 where ``s = 0`` (as the kernel does)."""
    return np.where(sig > 0, var_rate / (2.0 * np.where(sig > 0, sig, 1.0)), 0.0)
