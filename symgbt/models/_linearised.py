"""What the belief models of nonlinear systems compute beside their checks: the interval's
LQR gain by compiled Newton–Kleinman iterations, the nominal path's length, and the steering
(candidate controls rolled out over every edge length in one compiled function, one
Gauss–Newton step on the linearised reach of the sample).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from .._docs import shared
from ..dynamics import INTERNAL_STEPS, discrete_step, rk4
from ..geometry import Box
from ..kernels import bind_buffers, compiled_function, signature
from ._steering import control_spread

__all__ = ["LinearisedSteering", "NewtonGain", "Buffered", "length_function", "compiled_length",
           "compiled_step"]


def _control_spread_along(model, intervals):
    """The largest spread ``sqrt(βⱼᵀKΛKᵀβⱼ)`` of the feedback's control along each face of
    ``U`` over ``intervals`` intervals from the start under ``u_ref`` and under the centre of
    ``U``'s bounding box (the system's ``R`` at every measurement). The spread grows with
    the speed for a wheeled robot; at the corners of ``U`` it would leave no room to turn,
    so the steering box is a compromise and the check has the last word."""
    U = model.problem.control_bounds
    sig = np.zeros(len(U.unit_faces[1]))
    for run in model.reference_runs(intervals):
        for K, L, _ in run:
            sig = np.maximum(sig, control_spread(U, K, L))
    return sig


def steering_box(model):
    """The box the steering draws its controls in: ``U``'s bounding box, for a box ``U``
    tightened on each face by ``c(δ)`` times the feedback's control spread along it
    (:func:`_control_spread_along` over 20 intervals; a face whose tightening would close
    the box keeps its bound). The model keeps it (its ``steering_box``).

    Returns
    -------
    lo, hi : ndarray, shape (m,)
    """
    p = model.problem
    U = p.control_bounds
    lo, hi = U.bounding_box()
    if isinstance(U, Box):
        c = p.quantiles[~p.state_columns] * _control_spread_along(model, 20)
        d = U.dim
        tlo, thi = U.lo + c[d:], U.hi - c[:d]
        ok = tlo < thi
        lo, hi = np.where(ok, tlo, lo), np.where(ok, thi, hi)
    return lo, hi


#: Newton–Kleinman iterations of the compiled gain (quadratic convergence from the last
#: interval's gain; the residual test decides). Four left the car on env4 to the Hamiltonian
#: fallback on about one interval in five (a new edge's control far from the warm start's:
#: 18 446 times in six CT-RRT searches); six, 6 times in the same searches, whose first
#: solutions came 15 % sooner.
_NEWTON_ITERATIONS = 6

#: The Riccati residual (relative to its terms) the Newton–Kleinman gain is accepted at.
NEWTON_TOL = 1e-11


def _newton_gain(system, iterations, name="newton_gain"):
    """``(x, u, K0, Qx, Ru) -> (K, residual, minor)``: Newton–Kleinman on the Riccati equation
    of the linearisation at ``(x, u)`` from ``K0``: solve ``A_clᵀP + PA_cl + Qx + KᵀRuK = 0``
    (``A_cl = A − BK``, as a linear system in ``vec P``), then ``K = Ru⁻¹BᵀP``. ``residual``
    is the largest Riccati residual over ``1 + max|P|``, ``minor`` the smallest leading
    principal minor of ``P`` (all positive: ``P ≻ 0``).

    One iteration is one SX function (:func:`_newton_step`), folded ``iterations`` times (a
    loop in the generated C, not the iterations unrolled: the fixed-wing's six were 47 000
    instructions and 32-45 s of compiling, folded 3 s, and the same gains to the bit)."""
    n, m = system.n_states, system.n_controls
    step = _newton_step(system).fold(iterations)
    x, u = ca.MX.sym("x", n), ca.MX.sym("u", m)
    K0, Qx, Ru = ca.MX.sym("K0", m, n), ca.MX.sym("Qx", n, n), ca.MX.sym("Ru", m, m)
    z = step(ca.vertcat(ca.vec(K0), ca.MX.zeros(n * n)), x, u, Qx, Ru)
    K, P = ca.reshape(z[:m * n], m, n), ca.reshape(z[m * n:], n, n)
    residual, minor = _riccati_test(system)(P, x, u, Qx, Ru)
    return ca.Function(name, [x, u, K0, Qx, Ru], [K, residual, minor],
                       ["x", "u", "K0", "Qx", "Ru"], ["K", "residual", "minor"])


def _newton_step(system):
    """``([vec K; vec P_prev], x, u, Qx, Ru) -> [vec K⁺; vec P]``: one Newton–Kleinman
    iteration (``P`` from the Lyapunov equation of ``K``, ``K⁺ = Ru⁻¹BᵀP``; the previous
    ``P`` rides along unused, so that input and output match for the fold)."""
    n, m = system.n_states, system.n_controls
    z, x, u = ca.SX.sym("z", m * n + n * n), ca.SX.sym("x", n), ca.SX.sym("u", m)
    Qx, Ru = ca.SX.sym("Qx", n, n), ca.SX.sym("Ru", m, m)
    _, A, B = system.linearization(x, u)
    K = ca.reshape(z[:m * n], m, n)
    Acl = A - ca.mtimes(B, K)
    M = Qx + ca.mtimes(ca.mtimes(K.T, Ru), K)
    eye = ca.DM.eye(n)
    lyap = ca.kron(eye, Acl.T) + ca.kron(Acl.T, eye)
    P = ca.reshape(ca.solve(lyap, -ca.vec(M)), n, n)
    P = 0.5 * (P + P.T)
    K = ca.mtimes(ca.mtimes(ca.inv(Ru), B.T), P)
    return ca.Function("newton_step", [z, x, u, Qx, Ru], [ca.vertcat(ca.vec(K), ca.vec(P))],
                       {"cse": True})


def _riccati_test(system):
    """``(P, x, u, Qx, Ru) -> (residual, minor)`` of :func:`_newton_gain`."""
    n, m = system.n_states, system.n_controls
    P, x, u = ca.SX.sym("P", n, n), ca.SX.sym("x", n), ca.SX.sym("u", m)
    Qx, Ru = ca.SX.sym("Qx", n, n), ca.SX.sym("Ru", m, m)
    _, A, B = system.linearization(x, u)
    res = (ca.mtimes(A.T, P) + ca.mtimes(P, A)
           - ca.mtimes(ca.mtimes(ca.mtimes(P, B), ca.inv(Ru)), ca.mtimes(B.T, P)) + Qx)
    scale = 1 + ca.mmax(ca.fabs(P))
    minors = [ca.det(P[:i, :i]) for i in range(1, n + 1)]
    return ca.Function("riccati_test", [P, x, u, Qx, Ru],
                       [ca.mmax(ca.fabs(res)) / scale, ca.mmin(ca.vertcat(*minors))],
                       {"cse": True})


class NewtonGain:
    """The compiled :func:`_newton_gain` of a system, called through buffers."""

    def __init__(self, system, backend="auto"):
        self._call = _buffered(
            "symgbt_gain_", {"system": system.signature, "iterations": _NEWTON_ITERATIONS,
                             "form": "fold", "n": system.n_states, "m": system.n_controls},
            lambda name: _newton_gain(system, _NEWTON_ITERATIONS, name), backend)
        self._Qx, self._Ru = system.Qx, system.Ru

    def __call__(self, x, u, K0, Ru=None):
        return self._call(x, u, K0, self._Qx, self._Ru if Ru is None else Ru)

    def loop_parts(self):
        """The compiled function and its arrays for a loop in C
        (:attr:`Buffered.compiled`), the state weight ``Qx`` in its inputs and the control
        weight the system's (:meth:`set_weight`); None where it is not compiled."""
        f = self._call
        if f.compiled is None:
            return None
        f.set_input(3, self._Qx)
        f.set_input(4, self._Ru)
        return f.compiled

    def set_weight(self, Ru):
        """The control weight in the inputs, for a loop in C over them."""
        self._call.set_input(4, Ru)


def compiled_step(system, substeps, backend="auto"):
    """The discrete step of one interval (:func:`symgbt.dynamics.discrete_step`, ``substeps ×
    INTERNAL_STEPS`` RK4 steps: ``(x0, u, length) -> (x, F, H, W)``) compiled and called
    through buffers (:class:`Buffered`): the DT model's prediction and the exact connections'
    shooting. On CasADi's virtual machine one call of the unicycle's took 77 us."""
    return _buffered(
        "symgbt_step_", {"system": system.signature, "substeps": substeps,
                         "internal": INTERNAL_STEPS, "n": system.n_states,
                         "m": system.n_controls,
                         "noise": np.asarray(system.process_noise).tolist()},
        lambda name: discrete_step(system, substeps * INTERNAL_STEPS, name), backend)


def _buffered(prefix, spec, build, backend):
    """``build(name)`` (a CasADi function named ``name``) compiled into the cache under
    ``prefix`` and the signature of ``spec`` (everything compiled in), called through
    buffers (:class:`Buffered`)."""
    name = prefix + signature(spec)
    fn, _, library = compiled_function(name, lambda: build(name), backend)
    return Buffered(fn, library, name)


class Buffered:
    """A CasADi function called through preallocated buffers (no argument conversion):
    ``f(*arrays)`` copies the inputs in (vectors as they are, matrices column-major) and
    returns views of the outputs (column-major, their shapes), overwritten by the next call.

    Attributes
    ----------
    compiled : tuple or None
        ``(library, name, function, inputs, outputs)`` where the function is compiled (for a
        loop in C over the same arrays, :class:`symgbt.kernels.runs.LinearisedRun`), else
        None.
    """

    def __init__(self, fn, library=None, name=None):
        self._ins = [np.zeros(fn.nnz_in(i)) for i in range(fn.n_in())]
        # each dense input's buffer seen column-major in its shape: a matrix copies in at once
        self._mats = [a.reshape(fn.size_in(i), order="F") if fn.sparsity_in(i).is_dense()
                      else None for i, a in enumerate(self._ins)]
        outs = [np.zeros(fn.nnz_out(i)) for i in range(fn.n_out())]
        self._views = [o.reshape(fn.size_out(i), order="F") for i, o in enumerate(outs)]
        self._buf, self._eval = bind_buffers(fn, self._ins, outs)
        self.compiled = None if library is None else (library, name, fn, self._ins, outs)

    def set_input(self, i, value):
        """Input ``i``'s value for the next calls (a matrix column-major)."""
        v = np.asarray(value, dtype=float)
        if v.ndim == 2:
            self._mats[i][...] = v
        else:
            self._ins[i][:] = v

    def __call__(self, *args):
        for a, mat, v in zip(self._ins, self._mats, args):
            if getattr(v, "ndim", 0) != 2:
                a[:] = v
            elif mat is not None and mat.shape == v.shape:
                mat[...] = v
            else:
                a.reshape(v.shape[::-1])[...] = v.T
        self._eval()
        return self._views


#: RK4 steps per interval of the steering's rollouts and of the path length (proposals and
#: costs, not the belief: the check integrates it on its own grid).
_COARSE_STEPS = 4


def length_function(system, name="length"):
    """``(x, u) -> ∫ ‖ṗ‖ dt`` over one interval (the path length of the nominal)."""
    n = system.n_states
    pos = list(system.position)
    z, u = ca.SX.sym("z", n + 1), ca.SX.sym("u", system.n_controls)

    def rhs(zz, uu):
        xd = system.f(zz[:n], uu)
        return ca.vertcat(xd, ca.norm_2(xd[pos]))

    zT = rk4(lambda zz: rhs(zz, u), z, system.dt / _COARSE_STEPS, _COARSE_STEPS)
    x = ca.SX.sym("x", n)
    return ca.Function(name, [x, u], [ca.substitute(zT[n], z, ca.vertcat(x, 0))])


def compiled_length(system, backend="auto"):
    """:func:`length_function` compiled and called through buffers (:class:`Buffered`)."""
    return _buffered(
        "symgbt_length_", {"system": system.signature, "dt": system.dt,
                           "coarse": _COARSE_STEPS, "n": system.n_states,
                           "m": system.n_controls, "position": list(system.position)},
        lambda name: length_function(system, name), backend)


class LinearisedSteering:
    """The steering of one search for a nonlinear model.

    The controls drawn in the bounding box of ``U`` (those inside ``U``), clipped into ``U``
    tightened by the feedback's control spread (estimated once over 20 intervals from the
    start under a few held controls, as the LTI steering does with its transient), are
    rolled out over the edge's ``k`` intervals (RK4, :data:`_COARSE_STEPS` steps per interval:
    the steering only proposes, the check integrates the belief on its grid); the one ending
    nearest the sample is then improved by one Gauss–Newton step on the linearised reach,
    ``Δu = J⁺ (s − p(u))`` with ``J = ∂p/∂u`` by AD, clipped into the bounding box and kept
    when its end is nearer. The sampled coordinates are the problem's
    (:attr:`~symgbt.Problem.sample_indices`). The rollouts of every candidate over every edge
    length up to ``max_steps`` are one compiled function (:func:`_rollouts`).

    Parameters
    ----------
    model : ContinuousNonlinear
        The model.
    max_steps : int
        Most intervals of one edge.

    Attributes
    ----------
    reach : float
        The largest distance the sampled coordinates move from the start in one edge of
        ``max_steps`` intervals, over the corners of ``U``'s bounding box.
    adds_control : bool
        Whether the planners add the Gauss–Newton control to the drawn candidates unless
        told (``steer=None``): no. Aiming each edge's end at its sample makes the tree
        greedy: the drawn candidates alone, the nearest of them kept, found the first
        solutions in fewer iterations for every robot and environment measured (the
        unicycle on env6 in 3603 against 5121, median of 20 seeds; the kinematic car on
        env4 10/10 against 9/10 within 30 s; ``docs/results.rst``).
    """

    adds_control = False

    def __init__(self, model, max_steps):
        p, s = model.problem, model.system
        self.system, self.max_steps = s, max_steps
        self.idx = list(p.sample_indices)
        self.U = p.control_bounds
        self._box = isinstance(self.U, Box)
        self.lo, self.hi = model.steering_box
        self._H, self._g = self.U.unit_faces
        self.m = s.n_controls
        self.d = len(self.idx)
        self._diag = (np.arange(self.d), np.arange(self.d))     # JJᵀ's diagonal
        self._backend = model.backend
        self._step, self._substeps = None, model.substeps
        self._fns = {}
        corners = np.array(np.meshgrid(*zip(self.lo, self.hi))).reshape(self.m, -1).T
        x0 = p.start.mean
        P, _ = self._rollouts(len(corners))(x0, corners.T)
        ends = P[:, (max_steps - 1)::max_steps]
        self.reach = float(np.max(np.linalg.norm(ends.T - x0[self.idx], axis=1)))

    #: Gauss–Newton iterations of an exact connection (:meth:`connect`).
    CONNECT_ITERATIONS = 12

    @shared
    def connect(self, mean, target):
        """Controls that bring the nominal mean exactly to ``target`` in the fewest
        intervals, one per interval (RRBT's edges; the LTI steering's counterpart).

        For ``k = 1 .. max_steps`` a shooting problem: the mean after ``k`` intervals of the
        model's own nominal integration (RK4 with the kernel's steps, by the discrete step
        of the DT model, which also gives ``F = ∂x⁺/∂x`` and ``H = ∂x⁺/∂u``), solved by
        least-norm Gauss–Newton steps on every state (angles wrapped) from the held control
        the steering proposes, projected into the tightened box of ``U`` and halved until
        the residual falls; accepted at the first ``k`` where the residual falls to ``1e-9``
        of the distance with every control in the tightened set.

        {connect}
        """
        if self._step is None:
            self._step = compiled_step(self.system, self._substeps, self._backend)
        s, m = self.system, self.m
        tol = 1e-9 * max(1.0, float(np.abs(s.wrap(target - mean)).max()))
        scratch = np.zeros((1, m))
        for k in range(1, self.max_steps + 1):
            u0 = self(mean, target[self.idx], k, scratch, 0, True)
            if u0 is None:
                continue
            U = np.tile(u0, (k, 1))
            r, Fs, Hs = self._shoot(mean, target, U)
            for _ in range(self.CONNECT_ITERATIONS):
                err = float(np.abs(r).max())
                if err <= tol:
                    if self._box and np.all(U >= self.lo) and np.all(U <= self.hi):
                        return U
                    if not self._box and np.all(U @ self._H.T <= self._g):
                        return U
                    break
                # J = [F_{k-1}..F_1 H_0, ..., H_{k-1}]: the chain rule backwards
                J = np.empty((s.n_states, k * m))
                P = np.eye(s.n_states)
                for i in range(k - 1, -1, -1):
                    J[:, i * m:(i + 1) * m] = P @ Hs[i]
                    P = P @ Fs[i]
                step = (np.linalg.pinv(J) @ r).reshape(k, m)
                for _ in range(6):           # halve the step until the residual falls
                    V = np.clip(U + step, self.lo, self.hi) if self._box else U + step
                    rv, Fv, Hv = self._shoot(mean, target, V)
                    if np.abs(rv).max() < err:
                        U, r, Fs, Hs = V, rv, Fv, Hv
                        break
                    step = 0.5 * step
                else:
                    break                     # no descent from here
        return None

    def _shoot(self, mean, target, U):
        """The residual ``wrap(target − x_k)`` after the intervals of ``U`` and each
        interval's ``F``, ``H``."""
        x, Fs, Hs, dt = mean, [], [], self.system.dt
        for u in U:
            x, F, H, _ = self._step(x, u, dt)
            x = x[:, 0].copy()
            Fs.append(F.copy())
            Hs.append(H.copy())
        return self.system.wrap(target - x), Fs, Hs

    def _rollouts(self, c):
        """The compiled rollouts of ``c`` candidates (:func:`_rollouts`), built once."""
        f = self._fns.get(c)
        if f is None:
            f = self._fns[c] = _rollouts(self.system, self.idx, self.max_steps, c,
                                         self._backend)
        return f

    def __call__(self, mean, key, k, candidates, n_candidates, steer):
        """The nominal control of an edge (see the class docstring and
        :meth:`symgbt.models.lti.LeastSquaresSteering.__call__` for the arguments).

        Parameters
        ----------
        mean : ndarray, shape (n,)
            Mean at the edge's start.
        key : ndarray, shape (ns,)
            The sample.
        k : int
            Intervals of the edge.
        candidates : ndarray, shape (n_candidates + 1, m)
            Drawn controls; the last row is scratch space.
        n_candidates : int
            How many rows are drawn.
        steer : bool
            Whether to add the Gauss–Newton control.

        Returns
        -------
        ndarray, shape (m,) or None
        """
        nc = n_candidates
        cands = candidates[:nc] if nc else candidates[nc:nc + 1]
        if not nc:  # no drawn candidate: start from the middle of U's bounding box
            cands[0] = 0.5 * (self.lo + self.hi)
        if self._box:
            cands = np.clip(cands, self.lo, self.hi)
        else:
            cands = cands[(cands @ self._H.T <= self._g).all(axis=1)]
            if len(cands) == 0:
                return None
        c, K, m = len(cands), self.max_steps, self.m
        P, J = self._rollouts(c)(mean, cands.T)
        Pk = P[:, k - 1::K]                                  # (d, c): the ends after k
        d2 = ((Pk - key[:, None]) ** 2).sum(axis=0)
        i = int(np.argmin(d2))
        best = cands[i].copy()
        if not steer:
            return best
        j = i * K + k - 1
        Ji = J[:, j * m:(j + 1) * m]
        r = key - Pk[:, i]
        # the least-norm Gauss–Newton step Jᵀ(JJᵀ + εI)⁻¹ r
        JJ = Ji @ Ji.T
        JJ[self._diag] += 1e-9 * (1.0 + np.trace(JJ))
        u = candidates[nc]
        np.minimum(np.maximum(best + Ji.T @ np.linalg.solve(JJ, r), self.lo, out=u), self.hi,
                   out=u)
        if not self._box and not np.all(self._H @ u <= self._g):
            return best
        p2 = self._rollouts(1)(mean, u)[0][:, k - 1]
        return u if ((p2 - key) ** 2).sum() < d2[i] else best


def _rollouts(system, idx, max_steps, c, backend="auto"):
    """``(x, U) -> (P, J)`` through buffers (:class:`Buffered`) for ``c`` controls (the
    columns of ``U``) held from ``x``: the sampled coordinates after ``1 .. max_steps``
    intervals (column ``i K + k − 1`` of ``P``, ``K = max_steps``) and their Jacobians in
    the control (columns ``(i K + k − 1) m ...`` of ``J``), by RK4 with
    :data:`_COARSE_STEPS` steps per interval, compiled."""
    n, m = system.n_states, system.n_controls

    def build(name):    # one control's rollout, mapped over the c columns (a loop in C)
        x, u = ca.SX.sym("x", n), ca.SX.sym("u", m)
        Ps, Js, z = [], [], x
        for _ in range(max_steps):
            z = rk4(lambda a: system.f(a, u), z, system.dt / _COARSE_STEPS, _COARSE_STEPS)
            pk = z[idx]
            Ps.append(pk)
            Js.append(ca.jacobian(pk, u))
        one = ca.Function("rollout", [x, u], [ca.densify(ca.horzcat(*Ps)),
                                              ca.densify(ca.horzcat(*Js))], {"cse": True})
        X, U = ca.MX.sym("x", n), ca.MX.sym("U", m, c)
        return ca.Function(name, [X, U], one.map(c)(X, U))

    return _buffered("symgbt_steer_", {"system": system.signature, "dt": system.dt,
                                       "idx": list(map(int, idx)), "steps": max_steps,
                                       "c": c, "coarse": _COARSE_STEPS, "form": "map"},
                     build, backend)
