"""The compiled interval kernels: :class:`IntervalKernel` (LTI) and
:class:`LinearisedKernel` (a nonlinear system's belief linearised along the nominal), called
through preallocated buffers."""

from __future__ import annotations

import numpy as np

from .._docs import shared
from .._validation import as_choice, as_positive, as_vector
from ..barriers import CHECKS, RISKS
from ..constraints import Constraints
from ..dynamics import INTERNAL_STEPS, BeliefDynamics, DiscreteBeliefDynamics, FlowTables
from ..errors import ArgumentError, ArgumentTypeError, KernelCompileError
from ._compile import bind_buffers, compiled_function, signature
from ._emit import (
    IntervalOutput,
    _build_interval,
    _build_layout,
    _build_linearised,
    _certifiable,
    _linearised_layout,
    _pack,
    _signature,
    _unpack_check,
)
from .lanes import LANES, lane_function
from .reference import CertificationFlow
from .runs import KernelRun, LinearisedRun

__all__ = ["IntervalKernel", "IntervalOutput", "KernelLanes", "LinearisedKernel"]

#: The inputs of one interval that differ between the lanes of :meth:`IntervalKernel.lanes`
#: (the others, the gain, tables and constraints, are the kernel's own buffers, shared).
_PER_LANE = ("x0", "S0", "L0", "u", "R", "meas")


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

    Attributes
    ----------
    barrier_values : ndarray, shape (2, N, M)
        The last evaluation's ``h`` and ``ḣ + λh`` in one array (the outputs' own memory), so
        that one reduction tests both; with ``check="certified"``, shape (1, N − 1, M), the
        lower bounds.
    violations : ndarray, shape (1,)
        How many of :attr:`barrier_values` are not ``>= 0`` (NaN counts) after the last
        evaluation, counted in the kernel: the verdict of a uniform check without a
        reduction in numpy.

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
        self._lanes = None              # its lane form, compiled on the first lanes()

    # ---------------------------------------------------------- construction
    def _load(self, backend):
        """The interval function: from the disk cache, freshly compiled, or on the SX VM."""
        N = self.tables.taus.shape[0]
        fn, self.backend, self.library = compiled_function(
            self.name, lambda: _build_interval(self.dynamics, self.constraints, self._layout,
                                               self.risk, self.check, self.name, N), backend)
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
        if self.check != "certified":   # h and ḣ + λh side by side: one reduction tests both
            self.barrier_values = np.zeros((2, N, M))
            self._out[:2] = list(self.barrier_values)
        else:
            self.barrier_values = self._out[0][None]
        self._xe, self._Se, self._Le = np.zeros(n), np.zeros((n, n)), np.zeros((n, n))
        o = self._out
        if self.check == "certified":
            self._result = IntervalOutput(o[0], None, o[1] if tight else None,
                                          o[2] if tight else None, self._xe, self._Se, self._Le)
        else:
            self._result = IntervalOutput(o[0], o[1], o[2] if tight else None,
                                          o[3] if tight else None, self._xe, self._Se, self._Le)
        self.violations = np.zeros(1)
        self._outputs = [*o, self._xe, self._Se, self._Le, self.violations]
        self._buf, self._eval = bind_buffers(self._function, [self._in[nm] for nm in lay.names],
                                             self._outputs)
        self._run = None                # the compiled run loop, made on the first run()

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

    @shared
    def __call__(self, mean, Sigma, Lambda, u):
        """Evaluate one interval.

        {interval}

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

    def run(self, controls, rows=None, table=None, stop=True, sensing=None, sensor=None):
        """Consecutive intervals from the belief in the input buffers (:attr:`inputs`), each
        interval's end the next one's start, in one compiled call
        (:class:`~symgbt.kernels.runs.KernelRun`; on the SX virtual machine, or without a
        C compiler for the loop, the same loop in Python).

        Parameters
        ----------
        controls : ndarray, shape (k, m)
            Each interval's nominal control.
        rows : ndarray of int, shape (k,), optional
            Each interval's row of ``table``; without them every interval ends with the
            measurement in the buffers (:meth:`set_measurement`).
        table : tuple of ndarray, optional
            ``(R, measured)``: each row's measurement covariance (column-major, ``(r, p,
            p)`` or ``(r, p p)``) and whether it measures (``(r,)``, 1 or 0).
        stop : bool
            End the run at the first interval whose :attr:`violations` are not 0; its
            outputs are then the kernel's (:attr:`barrier_values`, for its verdict), and the
            inputs hold its start.
        sensing : SensingRegions, optional
            Without ``rows``: each interval's measurement that of the region its end mean
            lies in (:class:`~symgbt.kernels.runs.SensingRegions`), the interval evaluated
            again where it is not the one in the buffers; only where :attr:`compiled_runs`.
        sensor : int, optional
            With ``sensing``: the sensor whose measurement the buffers hold (None: not
            known); :attr:`run_sensor` is that after the run.

        Returns
        -------
        means : ndarray, shape (k, n)
        Sigma, Lambda : ndarray, shape (k, n, n)
            The belief after each interval (rows ``0 .. done − 1`` written).
        done : int
            The intervals run to their end (``k``, or the index of the one that stopped
            the run).
        """
        if self._run is None:
            self._run = self._run_loop()
        if sensing is not None:
            if not self.compiled_runs:
                raise ArgumentError("sensing needs the compiled run loop (compiled_runs); "
                                    "give each interval's rows instead.", "sensing")
            return self._run(controls, rows, table, stop, sensing, sensor)
        return self._run(controls, rows, table, stop)

    @property
    def compiled_runs(self):
        """Whether :meth:`run` is the compiled loop (else the same loop in Python)."""
        if self._run is None:
            self._run = self._run_loop()
        return isinstance(self._run, KernelRun)

    @property
    def run_sensor(self):
        """The sensor whose measurement the buffers hold after a run that decided them by
        ``sensing`` (None: not known)."""
        return self._run.sensor if isinstance(self._run, KernelRun) else None

    def _run_loop(self):
        if self.backend == "jit":
            try:
                return KernelRun(self.library, self.name, self._function,
                                 [self._in[nm] for nm in self._layout.names], self._outputs,
                                 (self._x0, self._S0, self._L0), self._u,
                                 (self._R, self._meas),
                                 (self._xe, self._Se, self._Le, self.violations))
            except (KernelCompileError, RuntimeError):
                pass
        return self._python_run

    def _python_run(self, controls, rows=None, table=None, stop=True):
        """:meth:`run` interval by interval from Python (the compiled loop's semantics)."""
        s = self.dynamics.system
        U = np.asarray(controls, dtype=float).reshape(len(controls), s.n_controls)
        k, n = U.shape[0], s.n_states
        X, S, L = np.empty((k, n)), np.empty((k, n, n)), np.empty((k, n, n))
        x0, S0, L0, u = self._x0, self._S0v, self._L0v, self._u
        for i in range(k):
            u[:] = U[i]
            if rows is not None:
                self._R[:] = np.ravel(table[0][rows[i]])
                self._meas[0] = table[1][rows[i]]
            self._eval()
            if stop and self.violations[0] != 0.0:
                return X, S, L, i
            X[i], S[i], L[i] = self._xe, self._Se, self._Le
            x0[:], S0[...], L0[...] = self._xe, self._Se, self._Le
        return X, S, L, k

    def chain(self, mean, Sigma, Lambda, controls, noises):
        """The belief at the start of each of consecutive intervals and after the last: each
        interval's end (the compiled flow and jump) the next one's start (:meth:`run`
        without a stop).

        Parameters
        ----------
        mean, Sigma, Lambda : ndarray
            The belief where the first interval starts (shapes (n,), (n, n), (n, n)).
        controls : ndarray, shape (k, m)
            Each interval's nominal control.
        noises : sequence of ndarray or None
            Each interval's measurement covariance at its end (None: no measurement).

        Returns
        -------
        means : ndarray, shape (k + 1, n)
        Sigma, Lambda : ndarray, shape (k + 1, n, n)
        """
        # the noises as a table of rows (a None keeps the R in the buffers, unmeasured)
        rows, Rs, meas, seen = [], [], [], {}
        for R in noises:
            r = seen.get(id(R))
            if r is None:
                r = seen[id(R)] = len(Rs)
                Rs.append(self._R.copy() if R is None else np.ravel(R, order="F"))
                meas.append(0.0 if R is None else 1.0)
            rows.append(r)
        self._x0[:], self._S0v[...], self._L0v[...] = mean, Sigma, Lambda
        X, S, L, _ = self.run(controls, np.array(rows, dtype=np.int64),
                              (np.array(Rs).reshape(len(Rs), self._R.size), np.array(meas)),
                              stop=False)
        return (np.concatenate([np.asarray(mean, float)[None], X]),
                np.concatenate([np.asarray(Sigma, float)[None], S]),
                np.concatenate([np.asarray(Lambda, float)[None], L]))

    @property
    def inputs(self):
        """The input buffers ``(mean, Sigma (flat), Lambda (flat), u)`` for in-place writes."""
        return self._x0, self._S0, self._L0, self._u

    def lanes(self, groups, steps=1):
        """This kernel for ``groups × LANES`` runs of ``steps`` intervals at once
        (:class:`KernelLanes`), or None where it has no lane form (no C compiler, the SX
        virtual machine, or an operation without one).

        Parameters
        ----------
        groups : int
            Groups of :data:`~symgbt.kernels.lanes.LANES` runs the buffers hold.
        steps : int
            Intervals per run the buffers hold.

        Returns
        -------
        KernelLanes or None
        """
        if self._lanes is None:
            if self.backend == "sx":
                self._lanes = False
            else:
                per = [nm in _PER_LANE for nm in self._layout.names]
                N = self.tables.taus.shape[0]
                self._lanes = lane_function(
                    self._function, lambda: _build_interval(
                        self.dynamics, self.constraints, self._layout, self.risk, self.check,
                        self.name, N), self.name, per) or False
        return KernelLanes(self, self._lanes, groups, steps) if self._lanes else None

    def __getstate__(self):
        raise TypeError("IntervalKernel holds compiled code and cannot be pickled; "
                        "rebuild it from its dynamics and constraints.")

    def __repr__(self):
        c = self.constraints
        return (f"IntervalKernel(backend={self.backend!r}, M={c.n_constraints}, "
                f"substeps={self.substeps}, risk={self.risk!r}, check={self.check!r})")


class KernelLanes:
    """An :class:`IntervalKernel` evaluated for many runs of intervals in one call
    (:meth:`IntervalKernel.lanes`): the kernel's algorithm over vectors of
    :data:`~symgbt.kernels.lanes.LANES` runs, each lane rounding exactly as the kernel does,
    and stepped from one interval to the next in compiled code (each interval's end belief
    is the next one's start). The gain, tables, constraints and quantiles are the kernel's
    own buffers (what :meth:`IntervalKernel.load` and :meth:`IntervalKernel.set_quantiles`
    set applies here too).

    Run ``r`` is lane ``r % LANES`` of group ``r // LANES``; the arrays below are views in
    the lanes' layout (assign into them), with the axes ``(groups, LANES)`` or, per
    interval, ``(steps, groups, LANES)`` first.

    Parameters
    ----------
    kernel : IntervalKernel
        The kernel.
    function : symgbt.kernels.lanes.LaneFunction
        Its compiled lane form.
    groups : int
        Groups of runs the buffers hold.
    steps : int
        Intervals per run the buffers hold.

    Attributes
    ----------
    groups, steps : int
        As given.
    mean : ndarray, shape (groups, LANES, n)
        Each run's mean at its start.
    Sigma : ndarray, shape (groups, LANES, n, n)
        Its estimation covariance there.
    Lambda : ndarray, shape (groups, LANES, n, n)
        Its estimate covariance there.
    u : ndarray, shape (steps, groups, LANES, m)
        Each interval's nominal control.
    R : ndarray, shape (steps, groups, LANES, p, p)
        Each interval's measurement covariance (column-major, as the kernel reads it).
    measured : ndarray, shape (steps, groups, LANES)
        1 where the interval ends with a measurement, 0 where it does not.
    end_mean, end_Sigma, end_Lambda : ndarray, shape (steps, groups, LANES, …)
        The beliefs after the update at each interval's end (``end_Sigma`` and
        ``end_Lambda`` as the kernel's own outputs).
    violations : ndarray, shape (steps, groups, LANES)
        How many barrier values of each interval are not ``>= 0``
        (:attr:`IntervalKernel.violations`).
    """

    def __init__(self, kernel, function, groups, steps=1):
        self.kernel, self.groups, self.steps = kernel, int(groups), int(steps)
        names = kernel._layout.names
        at = {nm: k for k, nm in enumerate(names)}
        stepped = [at["u"], at["R"], at["meas"]]
        ins, outs = function.buffers(self.groups, self.steps, stepped, (-4, -3, -2, -1))
        for k, nm in enumerate(names):
            if nm not in _PER_LANE:
                ins[k] = kernel._in[nm]           # shared: the kernel's own buffer
        s = kernel.dynamics.system
        n, m, p = s.n_states, s.n_controls, s.C.shape[0]
        lane = dict(zip(names, ins))
        self.mean = _rows(lane["x0"], (n,))
        self.Sigma, self.Lambda = _rows(lane["S0"], (n, n)), _rows(lane["L0"], (n, n))
        self.u, self.R = _rows(lane["u"], (m,)), _rows(lane["R"], (p, p))
        self.measured = _rows(lane["meas"], ())
        # outputs: h, ḣ + λh (the tight risk's capacity and risk), mean, Σ, Λ, violations
        self.end_mean, self.end_Sigma, self.end_Lambda = (
            _rows(outs[k], sh) for k, sh in zip((-4, -3, -2), ((n,), (n, n), (n, n))))
        self.violations = _rows(outs[-1], ())
        self._evaluate = function.bind(
            ins, outs, {at["x0"]: -4, at["S0"]: -3, at["L0"]: -2})

    def evaluate(self, active):
        """Evaluate ``len(active)`` intervals of the runs in turn.

        Parameters
        ----------
        active : sequence of int
            Interval ``s`` is evaluated for the first ``active[s]`` groups (non-increasing:
            a group's runs are done, or idle, after).
        """
        if len(active) > self.steps or (len(active) and max(active) > self.groups):
            raise ValueError(f"active must be at most {self.steps} steps of at most "
                             f"{self.groups} groups; got {list(active)!r}.")
        self._evaluate(active)


def _rows(a, shape):
    """A ``(…, groups, nnz, LANES)`` lane buffer seen as ``(…, groups, LANES, *shape)``."""
    return np.swapaxes(a, -1, -2).reshape(*a.shape[:-2], LANES, *shape)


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

    @shared
    def __call__(self, mean, Sigma, Lambda, u, K):
        """Evaluate one interval.

        {interval}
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

    def load_belief(self, mean, Sigma, Lambda):
        """The belief at the next interval's start, in the inputs (for :meth:`runner`'s
        runs).

        Parameters
        ----------
        mean : ndarray, shape (n,)
        Sigma, Lambda : ndarray, shape (n, n)
        """
        self._x0[:] = mean
        self._S0v[...] = Sigma
        self._L0v[...] = Lambda

    @property
    def gain(self):
        """The gain in the inputs, ``(m, n)`` (a view)."""
        return self._Kv

    @property
    def end_mean(self):
        """The mean after the last interval evaluated (a view)."""
        return self._xe

    def runner(self, gain, p_safe, tol, sensing=None):
        """Runs of intervals with their gains designed in one compiled call
        (:class:`~symgbt.kernels.runs.LinearisedRun`), or None where the kernel or the gain
        design is not compiled or there is no C compiler for the loop.

        Parameters
        ----------
        gain : tuple or None
            The compiled gain design's ``(library, name, function, inputs, outputs)``.
        p_safe : float
            The risk bound of the tight verdict.
        tol : float
            The residual the gain design is accepted at.
        sensing : SensingRegions, optional
            As for :class:`~symgbt.kernels.runs.LinearisedRun`.
        """
        if self.backend != "jit" or gain is None:
            return None
        o = self._out
        names = {"x0": self._x0, "S0": self._S0, "L0": self._L0, "u": self._u, "K": self._K,
                 "R": self._R, "meas": self._meas, "xe": self._xe, "Se": self._Se,
                 "Le": self._Le, "h": o[0], "cond": o[1],
                 "risk": o[3] if self.risk == "tight" else None}
        try:
            return LinearisedRun((self.library, self.name, self._function,
                                  [self._in[nm] for nm in self._layout.names],
                                  [*o, self._xe, self._Se, self._Le]), gain, names,
                                 self.check == "barrier", p_safe, tol, sensing)
        except (KernelCompileError, RuntimeError):
            return None

    def __getstate__(self):
        raise TypeError("LinearisedKernel holds compiled code and cannot be pickled.")

    def __repr__(self):
        return (f"LinearisedKernel(backend={self.backend!r}, M={self.constraints.n_constraints}, "
                f"substeps={self.substeps}, internal_steps={self.internal_steps})")
