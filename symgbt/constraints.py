"""The constraints of a problem, built once, and the goal test.

:class:`Constraints` is the one place that knows which constraints a problem has, in which
order, with which name and kind. Everything else (the compiled kernel and its numpy
reference, the belief models, the start check of a problem, the Monte-Carlo simulator, the
figures) reads them from here. The order is:

1. obstacles: the boxes first, then the general polytopes, one constraint each (its
   separating half-space is chosen per grid point);
2. state half-spaces ``αᵀx ≥ γ`` used directly: extra half-spaces, then the workspace
   faces, then the velocity faces (lower then upper bound, coordinate by coordinate);
3. the faces ``βᵀu ≥ η`` of the control set ``U``.

:meth:`Constraints.state_terms` and :meth:`Constraints.control_terms` evaluate, in numpy, the
margin ``αᵀx̄ − γ`` and spread ``σ = sqrt(αᵀΓα)`` of every constraint and their time
derivatives; ``h = margin − c(δ) σ``. :class:`GoalTest` is the goal condition
``P(x ∈ X_goal) ≥ 1 − P_safe``, bounded by Boole over the goal's faces.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from ._validation import as_vector
from .barriers import quantile_risk
from .errors import ArgumentTypeError, DimensionError
from .geometry import Box, Polytope

__all__ = ["Constraints", "GoalTest", "goal_risk", "KINDS"]

#: The kinds of constraint, in the order of :class:`Constraints`.
KINDS = ("obstacle", "halfspace", "workspace", "velocity", "control")

_AXES = "xyzw"


@dataclass(frozen=True, eq=False)
class Constraints:
    """The constraints checked along a plan, in the order of the module docstring.

    Build them with :meth:`build`.

    Attributes
    ----------
    n_states, n_controls : int
        Dimensions of the system.
    position : tuple of int
        State indices of the workspace coordinates.
    box_lo, box_hi : ndarray, shape (nb, d)
        Obstacle boxes.
    polytopes : list of (H, g)
        General obstacles with unit-norm rows ``H`` (k_i, d) and offsets ``g`` (k_i,).
    alpha : ndarray, shape (nh, n)
        State half-space normals (keep-ins), ``αᵀx >= γ``.
    gamma : ndarray, shape (nh,)
        State half-space offsets.
    beta : ndarray, shape (nu, m)
        Control face normals, ``βᵀu >= η``.
    eta : ndarray, shape (nu,)
        Control face offsets.
    kinds : tuple of str
        The kind of each constraint (one of :data:`KINDS`).
    names : tuple of str
        A readable name of each constraint (``"obstacles[2] Box(...)"``,
        ``"workspace bound p_x >= 0"``, ``"control bound u_y <= 10"``).
    """

    n_states: int
    n_controls: int
    position: tuple
    box_lo: np.ndarray
    box_hi: np.ndarray
    polytopes: list
    alpha: np.ndarray
    gamma: np.ndarray
    beta: np.ndarray
    eta: np.ndarray
    kinds: tuple
    names: tuple

    @classmethod
    def build(cls, system, obstacles=(), halfspaces=(), control_bounds=None,
              workspace=None, velocity_bounds=None):
        """Assemble the constraints of a problem.

        Parameters
        ----------
        system : LinearSystem
            The system (dimensions, position and velocity indices).
        obstacles : sequence of Polytope
            Obstacles in workspace coordinates; boxes get the closed-form separation.
        halfspaces : sequence of (alpha, gamma)
            Extra state half-spaces ``αᵀx >= γ`` (alpha of shape (n,)).
        control_bounds : Polytope, optional
            The control set ``U``; each face becomes a control constraint.
        workspace : Box, optional
            Workspace keep-in bounds (one half-space per face).
        velocity_bounds : Box, optional
            Keep-in bounds of the velocity components (the non-position states, in order).

        Returns
        -------
        Constraints
        """
        n, m, pos = system.n_states, system.n_controls, tuple(system.position)
        d = len(pos)
        for i, o in enumerate(obstacles):
            if not isinstance(o, Polytope):
                raise ArgumentTypeError(
                    f"obstacles[{i}] must be a Polytope; got {type(o).__name__}.",
                    f"obstacles[{i}]")
            if o.dim != d:
                raise DimensionError(
                    f"obstacles must be {d}-D (the workspace); got a {o.dim}-D polytope at "
                    f"obstacles[{i}].", f"obstacles[{i}]")
        order = [i for i, o in enumerate(obstacles) if isinstance(o, Box)] + \
                [i for i, o in enumerate(obstacles) if not isinstance(o, Box)]
        boxes = [obstacles[i] for i in order if isinstance(obstacles[i], Box)]
        polys = [obstacles[i] for i in order if not isinstance(obstacles[i], Box)]
        kinds = ["obstacle"] * len(order)
        names = [f"obstacles[{i}] {obstacles[i]!r}" for i in order]
        alpha, gamma = [], []
        for j, (a, g) in enumerate(halfspaces):
            alpha.append(as_vector(f"halfspaces[{j}] alpha", a, size=n))
            gamma.append(float(g))
            kinds.append("halfspace")
            names.append(f"halfspaces[{j}]")
        for box, idx, kind, label in ((workspace, pos, "workspace", "p"),
                                      (velocity_bounds, system.velocity, "velocity", "v")):
            if box is None:
                continue
            if box.dim != len(idx):
                raise DimensionError(
                    f"{kind} bounds must be {len(idx)}-D; got a {box.dim}-D box.",
                    "bounds" if kind == "workspace" else "velocity_bounds")
            for i, j in enumerate(idx):
                e = np.zeros(n)
                e[j] = 1.0
                alpha += [e, -e]
                gamma += [float(box.lo[i]), -float(box.hi[i])]
                kinds += [kind, kind]
                ax = _axis(i, box.dim)
                names += [f"{kind} bound {label}_{ax} >= {box.lo[i]:g}",
                          f"{kind} bound {label}_{ax} <= {box.hi[i]:g}"]
        beta, eta = np.zeros((0, m)), np.zeros(0)
        if control_bounds is not None:
            if control_bounds.dim != m:
                raise DimensionError(
                    f"control_bounds must be {m}-D; got a {control_bounds.dim}-D polytope.",
                    "control_bounds")
            Hn, gn = control_bounds.unit_faces
            beta, eta = -Hn, -gn
            kinds += ["control"] * len(eta)
            names += _control_names(control_bounds)
        return cls(
            n, m, pos,
            np.array([b.lo for b in boxes]).reshape(len(boxes), d),
            np.array([b.hi for b in boxes]).reshape(len(boxes), d),
            [p.unit_faces for p in polys],
            np.array(alpha).reshape(len(alpha), n),
            np.array(gamma, dtype=float),
            beta,
            eta,
            tuple(kinds),
            tuple(names),
        )

    # ---------------------------------------------------------------- sizes
    @property
    def n_boxes(self):
        """Number of obstacle boxes."""
        return self.box_lo.shape[0]

    @property
    def n_constraints(self):
        """Total number ``M`` of constraints."""
        return self.n_boxes + len(self.polytopes) + self.alpha.shape[0] + self.beta.shape[0]

    @property
    def n_state(self):
        """Number of state constraints (obstacles and keep-ins); the controls come after."""
        return self.n_constraints - self.beta.shape[0]

    @property
    def state_mask(self):
        """Boolean mask of the state constraints among the ``M``."""
        mask = np.zeros(self.n_constraints, dtype=bool)
        mask[: self.n_state] = True
        return mask

    # ---------------------------------------------------------------- numpy terms
    def state_halfspaces(self, X):
        """The half-space of every state constraint at a batch of means, in state space.

        Obstacle boxes take the half-space through the Euclidean closest point of the box to
        the mean position, general polytopes their face of largest margin (either way a
        half-space whose complement holds the obstacle); keep-ins their own. A mean inside a
        box has no separating half-space: ``inside`` says so and ``inside_margin`` is its
        largest face margin (``≤ 0``).

        Parameters
        ----------
        X : ndarray, shape (N, n)
            Means.

        Returns
        -------
        alpha : ndarray, shape (N, n_state, n)
            Normals (unit norm), lifted to the state.
        gamma : ndarray, shape (N, n_state)
            Offsets: the safe side is ``αᵀx >= γ``.
        inside : ndarray of bool, shape (N, n_state)
        inside_margin : ndarray, shape (N, n_state)
        """
        N, n = X.shape
        pos = list(self.position)
        P = X[:, pos]
        parts = []  # (alpha (N, k, n), gamma, inside, inside_margin)
        if self.n_boxes:
            lo, hi = self.box_lo, self.box_hi                             # (nb, d)
            q = np.clip(P[:, None, :], lo, hi)                            # (N, nb, d)
            dv = P[:, None, :] - q
            d2 = np.sum(dv * dv, axis=-1)
            inside = d2 <= 1e-24
            a = dv / np.sqrt(np.where(inside, 1.0, d2))[..., None]
            A = np.zeros((N, self.n_boxes, n))
            A[..., pos] = a
            im = np.maximum(np.max(P[:, None, :] - hi, axis=-1), np.max(lo - P[:, None, :],
                                                                        axis=-1))
            parts.append((A, np.sum(a * q, axis=-1), inside, im))
        for H, g in self.polytopes:
            j = np.argmax(P @ H.T - g, axis=1)
            A = np.zeros((N, 1, n))
            A[:, 0, pos] = H[j]
            parts.append((A, g[j][:, None], np.zeros((N, 1), bool), np.zeros((N, 1))))
        if self.alpha.shape[0]:
            k = self.alpha.shape[0]
            parts.append((np.broadcast_to(self.alpha, (N, k, n)),
                          np.broadcast_to(self.gamma, (N, k)), np.zeros((N, k), bool),
                          np.zeros((N, k))))
        if not parts:
            return (np.zeros((N, 0, n)), np.zeros((N, 0)), np.zeros((N, 0), bool),
                    np.zeros((N, 0)))
        return tuple(np.concatenate([p[i] for p in parts], axis=1) for i in range(4))

    def state_terms(self, X, Xd, G, Gd):
        """Margins and spreads of the state constraints at a batch of beliefs.

        With the half-spaces of :meth:`state_halfspaces` (inside a box: the largest face
        margin, ``≤ 0``, and no spread), ``σ̇ = αᵀΓ̇α / (2σ)`` (0 where σ = 0), the half-space
        held fixed.

        Parameters
        ----------
        X, Xd : ndarray, shape (N, n)
            Means and their time derivatives.
        G, Gd : ndarray, shape (N, n, n)
            Total covariances ``Γ = Σ + Λ`` and their time derivatives.

        Returns
        -------
        margin, sigma, dmargin, dsigma : ndarray, shape (N, n_state)
        """
        alpha, gamma, inside, im = self.state_halfspaces(X)
        sig, dsig = _spread(alpha, G, Gd)
        marg = np.einsum("Nkn,Nn->Nk", alpha, X) - gamma
        dm = np.einsum("Nkn,Nn->Nk", alpha, Xd)
        return (np.where(inside, im, marg), np.where(inside, 0.0, sig),
                np.where(inside, 0.0, dm), np.where(inside, 0.0, dsig))

    def control_terms(self, u, K, L, Ld):
        """Margins and spreads of the control faces: ``βᵀǔ − η`` and ``sqrt(βᵀKΛKᵀβ)``.

        Parameters
        ----------
        u : ndarray, shape (m,)
            Nominal control.
        K : ndarray, shape (m, n)
            Feedback gain.
        L, Ld : ndarray, shape (N, n, n)
            Estimate covariances ``Λ`` and their time derivatives.

        Returns
        -------
        margin, sigma, dmargin, dsigma : ndarray, shape (N, n_controls faces)
        """
        kb = self.beta @ K                                               # rows (Kᵀβ)ᵀ
        sig, dsig = _spread(kb, L, Ld)
        marg = np.broadcast_to(self.beta @ u - self.eta, sig.shape)
        return marg, sig, np.zeros_like(sig), dsig

    # ---------------------------------------------------------------- membership
    def state_violations(self, X):
        """Which states violate each kind of state constraint (deterministic membership).

        A state is in violation of an obstacle when its position lies in the (closed)
        obstacle, of a keep-in when ``αᵀx < γ``.

        Parameters
        ----------
        X : ndarray, shape (c, n)
            States.

        Returns
        -------
        dict of str to ndarray of bool, shape (c,)
            One entry per kind present among the state constraints.
        """
        out = {}
        Xt = np.ascontiguousarray(X.T)                 # one row per state: fast comparisons
        if self.n_boxes or self.polytopes:
            P = Xt[list(self.position)]
            hit = np.zeros(X.shape[0], dtype=bool)
            for lo, hi in zip(self.box_lo, self.box_hi):
                inside = (P[0] >= lo[0]) & (P[0] <= hi[0])
                for i in range(1, P.shape[0]):
                    inside &= (P[i] >= lo[i]) & (P[i] <= hi[i])
                hit |= inside
            for H, g in self.polytopes:
                hit |= (H @ P <= g[:, None]).all(axis=0)
            out["obstacle"] = hit
        for kind, faces in self._keep_in_groups:
            hit = None
            for j, sign, gamma, alpha in faces:
                bad = (Xt[j] < gamma if sign > 0 else Xt[j] > -gamma) if alpha is None \
                    else alpha @ Xt < gamma
                hit = bad if hit is None else hit | bad
            out[kind] = hit
        return out

    @functools.cached_property
    def _keep_in_groups(self):
        """The state half-spaces by kind, in order: ``(kind, faces)`` with each face
        ``(j, ±1, γ, None)`` when ``α = ±e_j`` (a bound on one state, compared directly) or
        ``(None, 0, γ, α)`` otherwise."""
        kinds = self.kinds[self.n_state - self.alpha.shape[0]: self.n_state]
        groups = {}
        for a, g, kind in zip(self.alpha, self.gamma, kinds):
            nz = np.flatnonzero(a)
            if len(nz) == 1 and abs(a[nz[0]]) == 1.0:
                face = (int(nz[0]), float(a[nz[0]]), float(g), None)
            else:
                face = (None, 0.0, float(g), a)
            groups.setdefault(kind, []).append(face)
        return list(groups.items())

    def control_violations(self, U):
        """Which controls lie outside ``U`` (``βᵀu < η`` on some face).

        Parameters
        ----------
        U : ndarray, shape (c, m)
            Controls.

        Returns
        -------
        ndarray of bool, shape (c,)
        """
        # one row per face, fast to combine (no face: nothing is outside)
        return np.logical_or.reduce(self.beta @ U.T < self.eta[:, None], axis=0)

    def __repr__(self):
        counts = {k: self.kinds.count(k) for k in KINDS if k in self.kinds}
        return f"Constraints(M={self.n_constraints}, {counts})"


def _axis(i, dim):
    return _AXES[i] if dim <= 4 else str(i)


def _control_names(U):
    if isinstance(U, Box):
        ax = [_axis(i, U.dim) for i in range(U.dim)]
        return ([f"control bound u_{a} <= {h:g}" for a, h in zip(ax, U.hi)]
                + [f"control bound u_{a} >= {lo:g}" for a, lo in zip(ax, U.lo)])
    Hn, gn = U.unit_faces
    return [f"control face {j} ({np.array2string(Hn[j], precision=3)}·u <= {gn[j]:.4g})"
            for j in range(len(gn))]


def _spread(a, cov, cov_dot):
    """σ = sqrt(aᵀ cov a) and σ̇ = aᵀ cov_dot a / (2σ) (0 where σ = 0), shape (N, k).

    ``a`` is (k, n) (fixed normals) or (N, k, n) (normals per grid point).
    """
    sub = "kn" if a.ndim == 2 else "Nkn"
    ss = np.einsum(f"{sub},Nnm,{sub[:-1]}m->Nk", a, cov, a)
    sd = np.einsum(f"{sub},Nnm,{sub[:-1]}m->Nk", a, cov_dot, a)
    sig = np.sqrt(np.maximum(ss, 0.0))
    dsig = np.where(ss > 0, sd / (2.0 * np.where(ss > 0, sig, 1.0)), 0.0)
    return sig, dsig


# --------------------------------------------------------------------------- goal
def goal_risk(goal, point, cov):
    """Boole bound on ``P(x ∉ goal)`` for ``x ~ N(point, cov)`` (workspace coordinates).

    Parameters
    ----------
    goal : Polytope
        The goal region.
    point : array_like, shape (d,) or (N, d)
        Mean position(s).
    cov : array_like, shape (d, d) or (N, d, d)
        Position covariance(s).

    Returns
    -------
    float or ndarray
        ``Σ_i Φ(−(g_i − h_iᵀp)/σ_i)`` over the goal's unit faces.
    """
    Hn, gn = goal.unit_faces
    p = np.asarray(point, dtype=float)
    cov = np.asarray(cov, dtype=float)
    s2 = np.einsum("kd,...de,ke->...k", Hn, cov, Hn)
    sig = np.sqrt(np.maximum(s2, 1e-300))
    return quantile_risk((gn - p @ Hn.T) / sig).sum(axis=-1)


class GoalTest:
    """``P(x ∈ X_goal) ≥ 1 − P_safe``, bounded by Boole over the goal's faces.

    With ``x ~ N(x̄, Γ)`` restricted to the workspace coordinates, the belief passes when
    ``Σ_i Φ(−(g_i − h_iᵀp̄)/σ_i) ≤ P_safe`` (unit face normals ``h_i``,
    ``σ_i² = h_iᵀΓ_p h_i``). Tested at measurement times.

    Parameters
    ----------
    goal : Polytope
        The goal region in workspace coordinates.
    position : sequence of int
        State indices of the workspace coordinates.
    p_safe : float
        The risk bound.
    """

    def __init__(self, goal, position, p_safe):
        self.goal = goal
        self.position = np.array(position)
        self.p_safe = float(p_safe)
        self._H, self._g = goal.unit_faces
        self._ix = np.ix_(self.position, self.position)
        self._half = self.p_safe < 0.5
        # the position as a view where it is consecutive states (the hot path's fast reject)
        pos = self.position
        consecutive = pos.size and np.array_equal(pos, np.arange(pos[0], pos[0] + pos.size))
        self._take = slice(int(pos[0]), int(pos[0]) + pos.size) if consecutive else pos
        # and before it, the goal's bounding box coordinate by coordinate (floats: a mean
        # outside it is outside the goal, the common case, decided in a few comparisons)
        lo, hi = goal.bounding_box()
        self._box = [(int(i), float(a), float(b)) for i, a, b in zip(pos, lo, hi)]

    def risk(self, mean, Sigma, Lambda):
        """Boole bound on ``P(x ∉ X_goal)``.

        Parameters
        ----------
        mean : ndarray, shape (n,)
            Mean.
        Sigma, Lambda : ndarray, shape (n, n)
            Covariances.

        Returns
        -------
        float
        """
        G = (Sigma + Lambda)[self._ix]
        return float(goal_risk(self.goal, mean[self.position], G))

    def __call__(self, mean, Sigma, Lambda):
        """Whether the belief meets the goal test: ``risk(mean, Sigma, Lambda) ≤ P_safe``.

        A mean outside the goal fails at once when ``P_safe < 1/2`` (at least half the mass
        is outside then).

        Parameters
        ----------
        mean, Sigma, Lambda : ndarray
            The belief, as for :meth:`risk`.

        Returns
        -------
        bool
        """
        if self._half:    # a mean outside the goal leaves at least half the mass outside
            for i, lo, hi in self._box:
                v = mean[i]
                if v < lo or v > hi:
                    return False
            if (self._H @ mean[self._take] - self._g).max() > 0.0:
                return False
        return self.risk(mean, Sigma, Lambda) <= self.p_safe

    def distance(self, mean):
        """Signed distance of the mean position to the goal (negative inside).

        The largest face violation, a lower bound of the Euclidean distance outside.

        Parameters
        ----------
        mean : ndarray, shape (n,)
            Mean.

        Returns
        -------
        float
        """
        return float(self.goal.signed_distance(mean[self.position]))
