"""Convex polytopes and separating half-spaces between a Gaussian belief and an obstacle.

Polytopes are in H-representation ``{p : H p <= g}`` in workspace coordinates (the
position components of the state). A safe half-space is ``{p : αᵀp >= γ}``.

Two separating half-spaces are offered:

* the *Euclidean* one through the point of the obstacle closest to the mean (closed form
  for boxes, a small QP for general polytopes). The compiled interval kernel uses it for
  boxes; for a general polytope obstacle the kernel uses the face of largest margin, a valid
  separating half-space that needs no QP per grid point;
* the *minimum-risk* one, maximising ``(αᵀx̄ − γ) / sqrt(αᵀΓα)``. It is the supporting
  hyperplane at ``q* = argmin_{q ∈ O} (x̄ − q)ᵀ Γ⁻¹ (x̄ − q)`` with ``α ∝ Γ⁻¹ (x̄ − q*)``, and its
  normalised margin is the Mahalanobis distance from the mean to the obstacle. For boxes it
  is found by enumerating the faces (closed form); for general polytopes by a cvxpy DPP
  problem solved with Clarabel, built once per polytope.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linprog

from ._validation import as_array, as_covariance, as_vector
from .errors import ArgumentError, ArgumentTypeError, DimensionError, PolytopeError, SolverError

__all__ = [
    "Polytope",
    "Box",
    "Halfspace",
    "closest_point_halfspace",
    "min_risk_halfspace",
    "normalized_margin",
    "lift_halfspace",
    "shortest_path_length",
]


#: Intersections of polytopes already built, by content (:meth:`Polytope.intersect`: the
#: planners and the models' feasibility screens ask it of the same target and workspace at
#: every search, and each construction solves linear programs).
_INTERSECTIONS = {}
_INTERSECTIONS_SIZE = 256


@dataclass(frozen=True)
class Halfspace:
    """The half-space ``{p : alpha^T p >= gamma}``.

    Attributes
    ----------
    alpha : ndarray, shape (d,)
        Normal pointing into the safe side.
    gamma : float
        Offset.
    """

    alpha: np.ndarray
    gamma: float

    def margin(self, point):
        """Signed margin ``alpha^T p - gamma`` (positive on the safe side).

        Parameters
        ----------
        point : array_like, shape (d,)
            A point.

        Returns
        -------
        float
        """
        return float(self.alpha @ np.asarray(point, dtype=float) - self.gamma)


class Polytope:
    """A bounded convex polytope ``{p : H p <= g}`` with non-empty interior.

    Parameters
    ----------
    H : array_like, shape (k, d)
        Face normals (one row per face, not necessarily unit).
    g : array_like, shape (k,)
        Face offsets.

    Raises
    ------
    PolytopeError
        If the polytope is empty, has an empty interior, or is unbounded.
    """

    def __init__(self, H, g):
        self.H = as_array("H", H, ndim=2)
        k, d = self.H.shape
        self.g = as_vector("g", g, size=k)
        if d == 0 or k < d + 1:
            raise PolytopeError(
                f"H must have at least d + 1 = {d + 1} rows to bound a polytope in {d}-D; "
                f"got shape {self.H.shape}."
            )
        norms = np.linalg.norm(self.H, axis=1)
        if np.any(norms == 0):
            raise PolytopeError(f"H must have no zero rows; got zero row {int(np.argmin(norms))}.")
        self._unit_H = self.H / norms[:, None]
        self._unit_g = self.g / norms
        self._center, self._radius = self._check_nonempty_bounded()
        self._separator = None

    # ------------------------------------------------------------ properties
    @property
    def dim(self):
        """Workspace dimension ``d``."""
        return self.H.shape[1]

    @property
    def n_faces(self):
        """Number of faces ``k``."""
        return self.H.shape[0]

    @property
    def unit_faces(self):
        """``(H, g)`` with unit-norm rows."""
        return self._unit_H, self._unit_g

    @property
    def chebyshev_center(self):
        """Centre of the largest inscribed ball."""
        return self._center.copy()

    def contains(self, point, tol=0.0):
        """Whether ``H p <= g + tol`` (unit-norm rows).

        Parameters
        ----------
        point : array_like, shape (d,) or (N, d)
            Point(s) in workspace coordinates.
        tol : float
            Slack on every face.

        Returns
        -------
        bool or ndarray of bool
        """
        p = np.asarray(point, dtype=float)
        return np.all(p @ self._unit_H.T <= self._unit_g + tol, axis=-1)

    def signed_distance(self, point):
        """Largest face violation ``max_i (h_iᵀp − g_i)/|h_i|`` (negative inside).

        Parameters
        ----------
        point : array_like, shape (d,) or (N, d)
            Point(s) in workspace coordinates.

        Returns
        -------
        float or ndarray
        """
        p = np.asarray(point, dtype=float)
        v = p @ self._unit_H.T - self._unit_g
        return v.max() if v.ndim == 1 else v.max(axis=-1)

    def bounding_box(self):
        """The smallest axis-aligned box holding the polytope, one LP per face of the box
        (solved once per polytope).

        Returns
        -------
        lo, hi : ndarray, shape (d,)
        """
        box = self.__dict__.get("_bbox")
        if box is None:
            box = self.__dict__["_bbox"] = self._bounding_box()
        return box[0].copy(), box[1].copy()

    def _bounding_box(self):
        d = self.dim
        lo, hi = np.empty(d), np.empty(d)
        for i in range(d):
            for sgn, out in ((1.0, lo), (-1.0, hi)):
                obj = np.zeros(d)
                obj[i] = sgn
                r = linprog(obj, A_ub=self._unit_H, b_ub=self._unit_g,
                            bounds=[(None, None)] * d, method="highs")
                out[i] = r.x[i]
        return lo, hi

    def intersect(self, other):
        """The intersection with another polytope of the same dimension.

        Parameters
        ----------
        other : Polytope
            The other polytope.

        Returns
        -------
        Polytope
            A :class:`Box` when both are boxes.

        Raises
        ------
        PolytopeError
            When the intersection is empty or has an empty interior.
        """
        if isinstance(self, Box) and isinstance(other, Box):
            return Box(np.maximum(self.lo, other.lo), np.minimum(self.hi, other.hi))
        key = (self.H.shape, self.H.tobytes(), self.g.tobytes(), other.H.shape,
               other.H.tobytes(), other.g.tobytes())
        hit = _INTERSECTIONS.get(key)
        if hit is None:
            hit = Polytope(np.vstack([self.H, other.H]), np.concatenate([self.g, other.g]))
            if len(_INTERSECTIONS) >= _INTERSECTIONS_SIZE:
                _INTERSECTIONS.pop(next(iter(_INTERSECTIONS)))
            _INTERSECTIONS[key] = hit
        return hit

    def contains_polytope(self, other, tol=1e-9):
        """Whether ``other`` lies inside this polytope: one LP per face, no vertices.

        Parameters
        ----------
        other : Polytope
            The polytope that may be inside.
        tol : float
            Slack on every face.

        Returns
        -------
        bool
        """
        Hn, gn = self.unit_faces
        oH, og = other.unit_faces
        d = self.dim
        for h, g in zip(Hn, gn):
            r = linprog(-h, A_ub=oH, b_ub=og, bounds=[(None, None)] * d, method="highs")
            if -r.fun > g + tol:
                return False
        return True

    def vertices(self):
        """Vertices (ordered counter-clockwise in 2-D), for polytopes of 1 to 3 dimensions.

        Enumerated with Qhull in 2-D and 3-D: meant for drawing. Enumeration takes time
        exponential in the dimension, so no check of a problem relies on it and it refuses
        more than 3 dimensions (draw a :meth:`projection` instead).

        Returns
        -------
        ndarray, shape (k, d)

        Raises
        ------
        ArgumentError
            For a polytope of more than 3 dimensions.
        """
        if self.dim == 1:
            lo, hi = self.bounding_box()
            return np.array([lo, hi])
        if self.dim > 3:
            raise ArgumentError(f"vertices() enumerates polytopes of up to 3 dimensions; this "
                                f"one has {self.dim} (use projection() or bounding_box()).",
                                "polytope")
        from scipy.spatial import ConvexHull, HalfspaceIntersection

        hs = np.hstack([self.H, -self.g[:, None]])
        pts = HalfspaceIntersection(hs, self._center).intersections
        hull = ConvexHull(pts)
        return pts[hull.vertices]

    def projection(self, axes=(0, 1), directions=64):
        """The polygon of the projection onto two coordinates (counter-clockwise vertices).

        Exact for boxes and for 2-D polytopes; otherwise the convex hull of the polytope's
        support points along ``directions`` directions of the plane (one LP each), which
        lies inside the true projection and touches it in every one of those directions.

        Parameters
        ----------
        axes : pair of int
            The two coordinates.
        directions : int
            Directions of the plane to support (ignored when the projection is exact).

        Returns
        -------
        ndarray, shape (k, 2)
        """
        i, j = (int(a) for a in axes)
        if self.dim == 2 and (i, j) == (0, 1):
            return self.vertices()
        if isinstance(self, Box):
            (x0, y0), (x1, y1) = self.lo[[i, j]], self.hi[[i, j]]
            return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
        from scipy.spatial import ConvexHull

        pts = []
        for ang in np.linspace(0, 2 * np.pi, int(directions), endpoint=False):
            obj = np.zeros(self.dim)
            obj[i], obj[j] = -np.cos(ang), -np.sin(ang)
            r = linprog(obj, A_ub=self._unit_H, b_ub=self._unit_g,
                        bounds=[(None, None)] * self.dim, method="highs")
            pts.append(r.x[[i, j]])
        pts = np.unique(np.round(np.array(pts), 12), axis=0)
        return pts[ConvexHull(pts).vertices]

    def lift(self, position, n):
        """The polytope in state space: rows of ``H`` placed on the ``position`` indices.

        Parameters
        ----------
        position : sequence of int
            State indices of the workspace coordinates.
        n : int
            State dimension.

        Returns
        -------
        H_x : ndarray, shape (k, n)
        g : ndarray, shape (k,)
        """
        position = tuple(position)
        if len(position) != self.dim:
            raise DimensionError(
                f"position must have {self.dim} indices for this polytope; got {len(position)}."
            )
        Hx = np.zeros((self.n_faces, n))
        Hx[:, position] = self.H
        return Hx, self.g.copy()

    def to_dict(self):
        """Plain-data form for saving."""
        return {"H": self.H.tolist(), "g": self.g.tolist()}

    @classmethod
    def from_dict(cls, data):
        """Inverse of :meth:`to_dict`; boxes come back as :class:`Box`."""
        if "lo" in data:
            return Box(data["lo"], data["hi"])
        return cls(data["H"], data["g"])

    def __repr__(self):
        return f"Polytope(faces={self.n_faces}, dim={self.dim})"

    def __getstate__(self):
        state = self.__dict__.copy()
        state["_separator"] = None  # cvxpy problems are rebuilt, never pickled
        return state

    # ------------------------------------------------------------ internals
    def _check_nonempty_bounded(self):
        k, d = self.H.shape
        # Chebyshev ball: max r s.t. h_i^T c + r |h_i| <= g_i (unit rows).
        c = np.zeros(d + 1)
        c[-1] = -1.0
        A = np.hstack([self._unit_H, np.ones((k, 1))])
        res = linprog(c, A_ub=A, b_ub=self._unit_g, bounds=[(None, None)] * d + [(0, None)],
                      method="highs")
        if res.status == 2:
            raise PolytopeError("the polytope {p : H p <= g} must be non-empty; got an empty set.")
        if res.status == 3:
            raise PolytopeError(
                "the polytope {p : H p <= g} must be bounded; got an unbounded set."
            )
        radius = float(res.x[-1])
        if radius <= 1e-12:
            raise PolytopeError(
                "the polytope {p : H p <= g} must have a non-empty interior; "
                "got a set of inscribed radius 0."
            )
        for i, sgn in itertools.product(range(d), (1.0, -1.0)):
            obj = np.zeros(d)
            obj[i] = -sgn
            r = linprog(obj, A_ub=self._unit_H, b_ub=self._unit_g,
                        bounds=[(None, None)] * d, method="highs")
            if r.status == 3:
                raise PolytopeError(
                    "the polytope {p : H p <= g} must be bounded; "
                    f"got a set unbounded along {'+' if sgn > 0 else '-'}e_{i}."
                )
        return res.x[:d], radius

    def _project(self, mean, cov_inv_factor):
        """Minimiser of ``|T (x̄ − q)|^2`` over the polytope (cvxpy DPP, Clarabel)."""
        if self._separator is None:
            self._separator = _ProjectionProgram(self)
        return self._separator.solve(mean, cov_inv_factor)

    def _best_face(self, mean, cov):
        """The face half-space with the largest normalised margin (used inside the set)."""
        Hn, gn = self._unit_H, self._unit_g
        margins = Hn @ mean - gn  # safe side of face i: h_i^T p >= g_i
        sig = np.sqrt(np.maximum(np.einsum("ij,jk,ik->i", Hn, cov, Hn), 1e-300))
        i = int(np.argmax(margins / sig))
        return Halfspace(Hn[i].copy(), float(gn[i]))


class Box(Polytope):
    """An axis-aligned box ``{p : lo <= p <= hi}``.

    Parameters
    ----------
    lo, hi : array_like, shape (d,)
        Lower and upper corners, ``lo < hi`` componentwise.
    """

    def __init__(self, lo, hi):
        lo = as_vector("lo", lo)
        hi = as_vector("hi", hi, size=lo.shape[0])
        if np.any(hi <= lo):
            i = int(np.argmax(hi <= lo))
            raise PolytopeError(
                "hi must exceed lo in every coordinate; "
                f"got lo[{i}] = {lo[i]} >= hi[{i}] = {hi[i]}."
            )
        self.lo, self.hi = lo, hi
        d = lo.shape[0]
        eye = np.eye(d)
        super().__init__(np.vstack([eye, -eye]), np.concatenate([hi, -lo]))

    def _check_nonempty_bounded(self):
        return 0.5 * (self.lo + self.hi), float(0.5 * np.min(self.hi - self.lo))

    def bounding_box(self):
        """The box itself: ``(lo, hi)``.

        Returns
        -------
        lo, hi : ndarray, shape (d,)
        """
        return self.lo.copy(), self.hi.copy()

    def vertices(self):
        """Vertices (counter-clockwise in 2-D): the ``2^d`` corners, up to 12 dimensions.

        Returns
        -------
        ndarray, shape (2^d, d)
        """
        if self.dim > 12:
            raise ArgumentError(f"vertices() lists the 2^d corners of boxes of up to 12 "
                                f"dimensions; this one has {self.dim} (use bounding_box()).",
                                "polytope")
        if self.dim == 1:
            return np.array([self.lo, self.hi])
        if self.dim == 2:
            (x0, y0), (x1, y1) = self.lo, self.hi
            return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
        return np.array(list(itertools.product(*zip(self.lo, self.hi))))

    def to_dict(self):
        """Plain-data form for saving."""
        return {"lo": self.lo.tolist(), "hi": self.hi.tolist()}

    def __repr__(self):
        return f"Box(lo={self.lo.tolist()}, hi={self.hi.tolist()})"


# --------------------------------------------------------------------------- separation
def _check_obstacle(obstacle):
    if not isinstance(obstacle, Polytope):
        raise ArgumentTypeError(f"obstacle must be a Polytope; got {type(obstacle).__name__}.",
                                "obstacle")


def closest_point_halfspace(obstacle, point):
    """Separating half-space through the obstacle's point closest to ``point``.

    ``alpha`` is the unit vector from the closest point to ``point``. When ``point`` lies in
    the obstacle no separating half-space exists and the face with the largest (negative)
    margin is returned.

    Parameters
    ----------
    obstacle : Polytope
        The obstacle.
    point : array_like, shape (d,)
        A workspace point (the belief's mean position).

    Returns
    -------
    Halfspace
    """
    _check_obstacle(obstacle)
    p = as_vector("point", point, size=obstacle.dim)
    if isinstance(obstacle, Box):
        q = np.clip(p, obstacle.lo, obstacle.hi)
    else:
        q = obstacle._project(p, np.eye(obstacle.dim))
    d = p - q
    dist = float(np.linalg.norm(d))
    if dist <= 1e-12 or obstacle.contains(p):
        return obstacle._best_face(p, np.eye(obstacle.dim))
    a = d / dist
    return Halfspace(a, float(a @ q))


def min_risk_halfspace(obstacle, mean, cov):
    """The separating half-space of least risk for ``N(mean, cov)``.

    Maximises ``(alpha^T mean − gamma) / sqrt(alpha^T cov alpha)`` over half-spaces that
    contain no point of the obstacle; ``alpha`` is returned with unit norm.

    Parameters
    ----------
    obstacle : Polytope
        The obstacle.
    mean : array_like, shape (d,)
        Mean position.
    cov : array_like, shape (d, d)
        Position covariance (symmetric positive definite).

    Returns
    -------
    Halfspace
    """
    _check_obstacle(obstacle)
    d = obstacle.dim
    mu = as_vector("mean", mean, size=d)
    cov = as_covariance("cov", cov, n=d, definite=True)
    if obstacle.contains(mu):
        return obstacle._best_face(mu, cov)
    P = np.linalg.inv(cov)
    if isinstance(obstacle, Box):
        q = _box_mahalanobis_projection(obstacle.lo, obstacle.hi, mu, P)
    else:
        T = np.linalg.cholesky(P).T
        q = obstacle._project(mu, T)
    a = P @ (mu - q)
    norm = float(np.linalg.norm(a))
    if norm <= 1e-14:
        return obstacle._best_face(mu, cov)
    a = a / norm
    return Halfspace(a, float(a @ q))


def normalized_margin(halfspace, mean, cov):
    """``(alpha^T mean − gamma) / sqrt(alpha^T cov alpha)``: the quantile ``c`` it allows.

    Parameters
    ----------
    halfspace : Halfspace
        The half-space.
    mean : array_like, shape (d,)
        Mean.
    cov : array_like, shape (d, d)
        Covariance.

    Returns
    -------
    float
    """
    a = halfspace.alpha
    return float((a @ np.asarray(mean) - halfspace.gamma) / np.sqrt(a @ np.asarray(cov) @ a))


def lift_halfspace(halfspace, position, n):
    """The state-space normal of a workspace half-space.

    Parameters
    ----------
    halfspace : Halfspace
        In workspace coordinates.
    position : sequence of int
        State indices of the workspace coordinates.
    n : int
        State dimension.

    Returns
    -------
    alpha_x : ndarray, shape (n,)
    gamma : float
    """
    a = np.zeros(n)
    a[list(position)] = halfspace.alpha
    return a, halfspace.gamma


def _box_mahalanobis_projection(lo, hi, mu, P):
    """argmin over the box of ``(mu − q)ᵀ P (mu − q)`` by enumerating the faces.

    The minimiser lies in the relative interior of exactly one face (a choice of free, lower
    or upper for every coordinate); on that face it is the unconstrained minimiser over the
    free coordinates. Every feasible candidate is an upper bound, so the least is optimal.
    """
    d = mu.shape[0]
    best, best_q = np.inf, None
    for pattern in itertools.product((0, 1, 2), repeat=d):
        q = mu.copy()
        fixed = [i for i, s in enumerate(pattern) if s]
        free = [i for i, s in enumerate(pattern) if not s]
        for i in fixed:
            q[i] = lo[i] if pattern[i] == 1 else hi[i]
        if free and fixed:
            dF = q[fixed] - mu[fixed]
            q[free] = mu[free] - np.linalg.solve(P[np.ix_(free, free)], P[np.ix_(free, fixed)] @ dF)
        if np.any(q < lo - 1e-12) or np.any(q > hi + 1e-12):
            continue
        r = mu - q
        val = float(r @ P @ r)
        if val < best:
            best, best_q = val, q
    return best_q


class _ProjectionProgram:
    """``min_q |c − T q|^2  s.t.  H q <= g`` as a DPP problem (parameters ``T``, ``c``)."""

    def __init__(self, polytope):
        import cvxpy as cp

        d = polytope.dim
        self.q = cp.Variable(d)
        self.T = cp.Parameter((d, d))
        self.c = cp.Parameter(d)
        Hn, gn = polytope.unit_faces
        self.constraint = Hn @ self.q <= gn
        self.problem = cp.Problem(cp.Minimize(cp.sum_squares(self.c - self.T @ self.q)),
                                  [self.constraint])

    def solve(self, mean, T):
        import cvxpy as cp

        self.T.value = T
        self.c.value = T @ mean
        try:
            self.problem.solve(solver=cp.CLARABEL)
        except cp.error.SolverError as exc:
            raise SolverError(f"projection onto the polytope failed: {exc}") from None
        if self.problem.status not in ("optimal", "optimal_inaccurate"):
            raise SolverError(f"projection onto the polytope failed: the solver reported "
                              f"{self.problem.status!r}.")
        return np.asarray(self.q.value, dtype=float)

    @property
    def duals(self):
        """Dual values of the face constraints (KKT certificate)."""
        return np.asarray(self.constraint.dual_value, dtype=float)


# --------------------------------------------------------------------------- shortest paths
def _segment_blocked(a, b, H, g, tol):
    """Whether the segment ``[a, b]`` passes through the interior of ``{p : H p <= g}``
    (touching its boundary is allowed): the parameters ``t`` with ``H(a + t(b − a)) < g − tol``
    on every face form an interval; the segment is blocked when it is not empty."""
    lo, hi = 0.0, 1.0
    ha, hd = H @ a, H @ (b - a)
    for i in range(len(g)):
        r = g[i] - tol - ha[i]
        if abs(hd[i]) < 1e-15:
            if r <= 0:
                return False
            continue
        t = r / hd[i]
        if hd[i] > 0:
            hi = min(hi, t)
        else:
            lo = max(lo, t)
        if lo >= hi:
            return False
    return hi - lo > 1e-12


def shortest_path_length(start, goal, obstacles, bounds=None, tol=1e-9):
    """The length of the shortest path from ``start`` to ``goal`` that avoids the interiors
    of ``obstacles`` (convex polygons in 2-D) and stays in ``bounds``: a lower bound of any
    plan's nominal path length.

    A shortest path among convex polygons bends only at their vertices, and its last leg
    either ends at a vertex of the (convex) goal or meets the goal's boundary at a right
    angle, i.e. at the projection of the last bend onto the goal. So it is the shortest path
    in the visibility graph of the start, the obstacle vertices and the goal vertices (edges
    that cross no obstacle's interior; Dijkstra) with a last leg to the projection where that
    leg is free.

    Parameters
    ----------
    start : array_like, shape (2,)
        The start point.
    goal : Polytope
        The goal region.
    obstacles : sequence of Polytope
        The obstacles.
    bounds : Box, optional
        The workspace; outside it counts as an obstacle (four slabs that reach ``1e-6`` into
        it, so that an obstacle touching its edge closes the way there).
    tol : float
        How far inside a face a segment must pass to be blocked.

    Returns
    -------
    float
        ``inf`` when no path exists.
    """
    import heapq

    a = as_vector("start", start, size=2)
    if not isinstance(goal, Polytope) or goal.dim != 2:
        raise ArgumentTypeError(f"goal must be a 2-D Polytope; got {goal!r}.", "goal")
    for i, o in enumerate(obstacles):
        if not isinstance(o, Polytope) or o.dim != 2:
            raise ArgumentTypeError(f"obstacles[{i}] must be a 2-D Polytope; got {o!r}.",
                                    "obstacles")
    obstacles = list(obstacles)
    if bounds is not None:
        lo, hi = bounds.bounding_box()
        big, e = 10.0 * float(np.max(hi - lo)) + 1.0, 1e-6
        obstacles += [Box([lo[0] - big, lo[1] - big], [lo[0] + e, hi[1] + big]),
                      Box([hi[0] - e, lo[1] - big], [hi[0] + big, hi[1] + big]),
                      Box([lo[0] - big, lo[1] - big], [hi[0] + big, lo[1] + e]),
                      Box([lo[0] - big, hi[1] - e], [hi[0] + big, hi[1] + big])]
    faces = [o.unit_faces for o in obstacles]
    free = lambda p, q: not any(_segment_blocked(p, q, H, g, tol) for H, g in faces)  # noqa
    corners = goal.vertices()
    nodes = [a] + [v for o in obstacles for v in o.vertices()] + list(corners)
    # a vertex inside another obstacle is on no path
    pts = np.array([v for v in nodes if not any(np.all(H @ v < g - tol) for H, g in faces)])
    to_goal = np.full(len(pts), np.inf)
    for i, v in enumerate(pts):
        q = _polygon_projection(corners, v)
        if free(v, q):
            to_goal[i] = float(np.linalg.norm(v - q))
    dist = np.full(len(pts), np.inf)
    dist[0] = 0.0
    best = np.inf
    heap = [(0.0, 0)]
    done = np.zeros(len(pts), dtype=bool)
    while heap:
        d, i = heapq.heappop(heap)
        if done[i]:
            continue
        if d >= best:
            break
        done[i] = True
        best = min(best, d + to_goal[i])
        for j in np.flatnonzero(~done):
            nd = d + float(np.linalg.norm(pts[j] - pts[i]))
            if nd < dist[j] and nd < best and free(pts[i], pts[j]):
                dist[j] = nd
                heapq.heappush(heap, (nd, j))
    return float(best)


def _polygon_projection(corners, point):
    """The point of the convex polygon with ``corners`` (in order) nearest to ``point``."""
    if np.all([_cross(corners[i], corners[(i + 1) % len(corners)], point) >= 0
               for i in range(len(corners))]):
        return point.copy()                                     # inside (counter-clockwise)
    best, best_d = None, np.inf
    for i in range(len(corners)):
        p, q = corners[i], corners[(i + 1) % len(corners)]
        e = q - p
        t = np.clip((point - p) @ e / max(e @ e, 1e-300), 0.0, 1.0)
        c = p + t * e
        d = float(np.linalg.norm(point - c))
        if d < best_d:
            best, best_d = c, d
    return best


def _cross(p, q, r):
    """``(q − p) × (r − p)``: positive when ``r`` is left of ``p → q``."""
    return (q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0])
