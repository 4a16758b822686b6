"""Consecutive intervals of a compiled interval kernel in one call: a C loop over the
kernel's own compiled function (:meth:`symgbt.kernels.IntervalKernel.run`).

A planner's edge is a run of up to ``max_steps`` intervals, each one's end belief the next
one's start. The loop here calls the kernel's symbol with the kernel's own input and output
arrays, so every interval is the computation a single call makes, bit for bit, and the
copies between intervals are ``memcpy`` of those arrays (per interval 9.9 µs against 11.7
µs called one by one for env4's double integrator, ``benchmarks/bench_kernel.py``).

A nonlinear system's edge (:class:`LinearisedRun`) designs each interval's gain before its
check: the loop there calls two compiled functions per interval, the Newton–Kleinman gain
from the previous interval's (the model's own acceptance test on its residual and minors)
and the linearised kernel with it, decides the measurement at the interval's end from the
end mean's sensing region (the kernel evaluated again where it changes, as the model's
interval by interval check does) and tests the grid's barrier values; it hands back to
the caller the interval whose gain the Newton iterations do not accept (the caller designs
that one otherwise) and the interval that fails the check (the caller names the
constraint from the kernel's outputs).
"""

from __future__ import annotations

import ctypes

import numpy as np

from ._compile import compiled_library, signature

__all__ = ["KernelRun", "LinearisedRun"]

_SOURCE = r"""
#include <stdint.h>
#include <string.h>
typedef long long casadi_int;
typedef int (*kernel_fn)(const double **arg, double **res, casadi_int *iw, double *w, int mem);

/* Sensing regions decided in a loop: regions of them (-1: not decided here), faces rows of H
   (d columns) and g, region r's faces starts[r] .. starts[r+1]-1, on the state coordinates
   pos of the end mean; each sensor's row of Rtab (pp doubles) and meastab (1 where it
   measures), row 0 outside; the sensor the kernel's measurement is of (-2: none yet). */
typedef struct {
  int64_t regions, d;
  const int64_t *pos, *starts;
  const double *H, *g, *Rtab, *meastab;
  int64_t sensor;
} Regions;

/* The sensor at the end mean xe: the first region holding its position, else -1. */
static int64_t sensor_at(const Regions *s, const double *xe) {
  for (int64_t r = 0; r < s->regions; r++) {
    int inside = 1;
    for (int64_t f = s->starts[r]; f < s->starts[r + 1] && inside; f++) {
      double v = 0.0;
      for (int64_t j = 0; j < s->d; j++) v += s->H[f * s->d + j] * xe[s->pos[j]];
      inside = v <= s->g[f];
    }
    if (inside) return r;
  }
  return -1;
}

/* Whether the measurement at the end xe is another than the one in (R, meas): then the
   sensor's is loaded (the caller evaluates again). */
static int resensed(Regions *s, const double *xe, double *R, double *meas, size_t pp) {
  if (s->regions < 0) return 0;
  int64_t r = sensor_at(s, xe);
  if (r == s->sensor) return 0;
  memcpy(R, s->Rtab + (r + 1) * pp, pp * sizeof(double));
  meas[0] = s->meastab[r + 1];
  s->sensor = r;
  return 1;
}

/* A compiled function called on its own argument and result arrays and work. */
typedef struct {
  void *f;
  const double **arg;
  double **res;
  casadi_int *iw;
  double *w;
} Fn;

static int call(const Fn *fn) {
  return ((kernel_fn)fn->f)(fn->arg, fn->res, fn->iw, fn->w, 0);
}

/* The end (xe, Se, Le) recorded in the row e and made the next interval's start. */
static void record(double *e, const double *xe, const double *Se, const double *Le,
                   double *x0, double *S0, double *L0, size_t n) {
  const size_t nn = n * n;
  memcpy(e, xe, n * sizeof(double));
  memcpy(e + n, Se, nn * sizeof(double));
  memcpy(e + n + nn, Le, nn * sizeof(double));
  memcpy(x0, xe, n * sizeof(double));
  memcpy(S0, Se, nn * sizeof(double));
  memcpy(L0, Le, nn * sizeof(double));
}

/* A compiled interval kernel: its function, its argument and result arrays and work, where
   its belief, control and measurement inputs and its end-belief and violation outputs are
   (n states, m controls, pp entries of R), and a run's controls U, measurement rows (NULL:
   the kernel's own throughout, or the sensing regions' at each end) with their table (Rtab:
   pp doubles a row, meastab: 1 where it measures) and the record of its ends (each row
   n + 2 n n doubles: mean, Sigma, Lambda). */
typedef struct {
  Fn fn;
  double *x0, *S0, *L0, *u, *R, *meas;
  const double *xe, *Se, *Le, *viol;
  int64_t n, m, pp;
  const double *U;
  const int64_t *rows;
  const double *Rtab, *meastab;
  double *ends;
  Regions sense;
} Kernel;

/* Intervals 0 .. count-1 from the belief in the kernel's inputs, each interval's end the
   next one's start, interval i under the control U[i] (and the measurement of row rows[i],
   or of the region its end lies in), each end recorded. With stop the run ends at the first
   interval whose violation count is not 0 (its outputs stay in the kernel's, its start in
   the inputs). Returns the intervals recorded, or -1 - i when the kernel's function failed
   at interval i. */
int64_t run(Kernel *k, int64_t count, int stop) {
  const size_t n = (size_t)k->n, row = n + 2 * n * n;
  for (int64_t i = 0; i < count; i++) {
    memcpy(k->u, k->U + i * k->m, (size_t)k->m * sizeof(double));
    if (k->rows) {
      memcpy(k->R, k->Rtab + k->rows[i] * k->pp, (size_t)k->pp * sizeof(double));
      k->meas[0] = k->meastab[k->rows[i]];
    }
    if (call(&k->fn)) return -1 - i;
    if (!k->rows && resensed(&k->sense, k->xe, k->R, k->meas, (size_t)k->pp)
        && call(&k->fn)) return -1 - i;
    if (stop && k->viol[0] != 0.0) return i;
    record(k->ends + i * row, k->xe, k->Se, k->Le, k->x0, k->S0, k->L0, n);
  }
  return count;
}

/* A linearised kernel and its gain design (see LinearisedRun): the kernel's belief, control,
   gain and measurement inputs and its end-belief and barrier outputs (checks values of h
   and of the barrier condition, or with risk the grid's needed risks, nrisk of them), the
   gain's state, control and warm-start inputs and its gain, residual and minor outputs; the
   sensing regions; a run's controls U and the record of its ends (each row n + 2 n n + m n
   doubles: mean, Sigma, Lambda, gain); after a run, status and the interval it ended at. */
typedef struct {
  Fn kernel, gain;
  double *x0, *S0, *L0, *u, *K, *R, *meas;
  const double *xe, *Se, *Le, *h, *cond, *risk;
  double *gx, *gu, *gK0;
  const double *gK, *gres, *gminor;
  int64_t n, m, pp, checks, nrisk, barrier;
  double p_safe, tol;
  Regions sense;
  const double *U;
  double *ends;
  int64_t status;
} Linearised;

/* Whether every grid point holds (NaN does not). */
static int holds(const Linearised *k) {
  if (k->risk) {
    for (int64_t i = 0; i < k->nrisk; i++) if (!(k->risk[i] <= k->p_safe)) return 0;
    return 1;
  }
  for (int64_t i = 0; i < k->checks; i++) if (!(k->h[i] >= 0.0)) return 0;
  if (k->barrier)
    for (int64_t i = 0; i < k->checks; i++) if (!(k->cond[i] >= 0.0)) return 0;
  return 1;
}

/* Intervals 0 .. count-1 from the belief in the kernel's inputs and the warm start in the
   gain's, interval i under U[i], each one's gain designed from the previous one's and each
   end recorded. Returns the intervals recorded, with status 0 (all of them), 1 (interval i
   fails the check: the kernel's outputs are its), 2 (interval i's gain is not accepted: the
   inputs hold its start) or 3 (a compiled function failed at interval i). */
int64_t run_linearised(Linearised *k, int64_t count) {
  const size_t n = (size_t)k->n, m = (size_t)k->m, nn = n * n, mn = m * n;
  const size_t row = n + 2 * nn + mn;
  k->status = 0;
  for (int64_t i = 0; i < count; i++) {
    memcpy(k->u, k->U + i * k->m, m * sizeof(double));
    memcpy(k->gu, k->u, m * sizeof(double));
    memcpy(k->gx, k->x0, n * sizeof(double));
    if (call(&k->gain)) { k->status = 3; return i; }
    if (!(k->gres[0] <= k->tol && k->gminor[0] > 0.0)) { k->status = 2; return i; }
    memcpy(k->K, k->gK, mn * sizeof(double));
    if (call(&k->kernel)) { k->status = 3; return i; }
    if (resensed(&k->sense, k->xe, k->R, k->meas, (size_t)k->pp) && call(&k->kernel)) {
      k->status = 3;
      return i;
    }
    if (!holds(k)) { k->status = 1; return i; }
    double *e = k->ends + i * row;
    record(e, k->xe, k->Se, k->Le, k->x0, k->S0, k->L0, n);
    memcpy(e + n + 2 * nn, k->K, mn * sizeof(double));
    memcpy(k->gK0, k->K, mn * sizeof(double));
  }
  return count;
}
"""

_P = ctypes.c_void_p


class _Fn(ctypes.Structure):
    _fields_ = [("f", _P), ("arg", _P), ("res", _P), ("iw", _P), ("w", _P)]


class _Regions(ctypes.Structure):
    _fields_ = ([("regions", ctypes.c_int64), ("d", ctypes.c_int64)]
                + [(nm, _P) for nm in ("pos", "starts", "H", "g", "Rtab", "meastab")]
                + [("sensor", ctypes.c_int64)])


class _Kernel(ctypes.Structure):
    _fields_ = [("fn", _Fn), ("x0", _P), ("S0", _P), ("L0", _P), ("u", _P), ("R", _P), ("meas", _P),
                ("xe", _P), ("Se", _P), ("Le", _P), ("viol", _P),
                ("n", ctypes.c_int64), ("m", ctypes.c_int64), ("pp", ctypes.c_int64),
                ("U", _P), ("rows", _P), ("Rtab", _P), ("meastab", _P), ("ends", _P),
                ("sense", _Regions)]


class SensingRegions:
    """Sensing regions as the loops decide them at each interval's end (the C structure
    and the arrays it reads).

    Parameters
    ----------
    positions : sequence of int
        The state coordinates of the workspace position.
    faces : tuple
        ``(H, g, starts)`` (:meth:`symgbt.Sensing.faces`): the regions' faces ``H p <= g``
        stacked, region ``r``'s rows ``starts[r] .. starts[r+1] − 1``; the first region
        holding the end mean's position is its sensor, none ``-1``.
    table : tuple of ndarray
        Each sensor's ``(R, measured)`` rows, row 0 for ``-1``
        (:func:`symgbt.models._lanes.noise_table`).
    """

    def __init__(self, positions, faces, table):
        H, g, starts = faces
        Rtab, meastab = table
        self._arrays = (np.ascontiguousarray(positions, dtype=np.int64),
                        np.ascontiguousarray(starts, dtype=np.int64),
                        np.ascontiguousarray(H, dtype=float),
                        np.ascontiguousarray(g, dtype=float),
                        np.ascontiguousarray(Rtab, dtype=float).reshape(len(meastab), -1),
                        np.ascontiguousarray(meastab, dtype=float))
        self.struct = _Regions(len(starts) - 1, np.shape(H)[1],
                               *(a.ctypes.data for a in self._arrays), -2)

    @staticmethod
    def none():
        """No regions: the loop keeps the kernel's measurement."""
        return _Regions(-1, 0, None, None, None, None, None, None, -2)


class _Linearised(ctypes.Structure):
    _fields_ = ([("kernel", _Fn), ("gain", _Fn)]
                + [(nm, _P) for nm in ("x0", "S0", "L0", "u", "K", "R", "meas", "xe", "Se",
                                       "Le", "h", "cond", "risk", "gx", "gu", "gK0", "gK",
                                       "gres", "gminor")]
                + [(nm, ctypes.c_int64) for nm in ("n", "m", "pp", "checks", "nrisk",
                                                   "barrier")]
                + [("p_safe", ctypes.c_double), ("tol", ctypes.c_double),
                   ("sense", _Regions), ("U", _P), ("ends", _P), ("status", ctypes.c_int64)])


_LIBRARY = []

#: The loops' flags: no contraction into fused multiply-adds, so that the sensing regions'
#: face products round as numpy's do.
_FLAGS = ("-ffp-contract=off",)


def _driver():
    """The compiled loops (once per process), or None without a compiler."""
    if not _LIBRARY:
        lib = compiled_library("symgbt_runs_" + signature({"what": "runs", "source": _SOURCE,
                                                           "flags": list(_FLAGS)}),
                               _SOURCE, _FLAGS, "the kernel's run loop")
        if lib is not None:
            lib.run.restype = ctypes.c_int64
            lib.run.argtypes = [_P, ctypes.c_int64, ctypes.c_int]
            lib.run_linearised.restype = ctypes.c_int64
            lib.run_linearised.argtypes = [_P, ctypes.c_int64]
        _LIBRARY.append(lib)
    return _LIBRARY[0]


def _function(library, name, function, inputs, outputs):
    """A compiled function's symbol with argument and result arrays over ``inputs`` and
    ``outputs`` and its work, and what must stay alive while it is called."""
    fn = ctypes.cast(ctypes.CDLL(str(library))[name], _P).value
    arg = (_P * max(function.sz_arg(), len(inputs)))(*[a.ctypes.data for a in inputs])
    res = (_P * max(function.sz_res(), len(outputs)))(*[a.ctypes.data for a in outputs])
    iw = np.zeros(max(function.sz_iw(), 1), dtype=np.int64)
    w = np.zeros(max(function.sz_w(), 1))
    return (fn, ctypes.addressof(arg), ctypes.addressof(res), iw.ctypes.data,
            w.ctypes.data), (inputs, outputs, arg, res, iw, w)


class KernelRun:
    """An :class:`~symgbt.kernels.IntervalKernel`'s compiled function driven over runs of
    intervals by the C loop (see the module docstring).

    Parameters
    ----------
    library : str or Path
        The kernel's compiled library.
    name : str
        Its function's symbol.
    function : casadi.Function
        The function (its work sizes).
    inputs, outputs : sequence of ndarray
        The kernel's input and output arrays, in the function's order (kept alive here:
        the loop holds their addresses).
    belief, control, measurement, ends : tuple of ndarray
        Which of them are ``(x0, S0, L0)``, ``u``, ``(R, meas)`` and ``(mean, Sigma,
        Lambda, violations)`` at the end.
    """

    def __init__(self, library, name, function, inputs, outputs, belief, control,
                 measurement, ends):
        lib = _driver()
        if lib is None:
            raise RuntimeError("no C compiler for the run loop")
        self._call = lib.run
        fn, self._keep = _function(library, name, function, inputs, outputs)
        x0, S0, L0 = belief
        R, meas = measurement
        xe, Se, Le, viol = ends
        self.n, self.m = x0.size, control.size
        self._kernel = k = _Kernel(_Fn(*fn), *(a.ctypes.data for a in (
            x0, S0, L0, control, R, meas, xe, Se, Le, viol)), self.n, self.m, R.size)
        k.sense = SensingRegions.none()
        self._none, self._sensing = k.sense, None
        self._address = ctypes.addressof(k)
        self._room, self._table = 0, None
        self._grow(8)

    def _grow(self, k):
        """Room for runs of ``k`` intervals: the controls, rows and ends the loop reads and
        writes, their addresses set once."""
        self._room = max(k, 2 * self._room, 8)
        n = self.n
        self._U = np.zeros((self._room, self.m))
        self._rows = np.zeros(self._room, dtype=np.int64)
        self._ends = np.zeros((self._room, n + 2 * n * n))
        kern = self._kernel
        kern.U, kern.ends = self._U.ctypes.data, self._ends.ctypes.data
        self._rows_at = self._rows.ctypes.data

    @property
    def sensor(self):
        """The sensor of the kernel's measurement after a run that decided them by
        regions (None: not known)."""
        v = int(self._kernel.sense.sensor)
        return None if v == -2 or self._sensing is None else v

    def __call__(self, controls, rows=None, table=None, stop=True, sensing=None,
                 sensor=None):
        """Run ``controls`` (see :meth:`symgbt.kernels.IntervalKernel.run`)."""
        k, n = len(controls), self.n
        if k > self._room:
            self._grow(k)
        self._U[:k] = controls
        kern = self._kernel
        if sensing is not self._sensing:      # (kept: the loop reads its arrays by address)
            kern.sense = self._none if sensing is None else sensing.struct
            self._sensing = sensing
        if sensing is not None:
            kern.sense.sensor = -2 if sensor is None else int(sensor)
        if rows is None:
            kern.rows = None
        else:
            self._rows[:k] = rows
            kern.rows = self._rows_at
            if table is not self._table:      # (kept: the loop reads it by address)
                R, meas = (np.ascontiguousarray(t, dtype=float) for t in table)
                kern.Rtab, kern.meastab = R.ctypes.data, meas.ctypes.data
                self._table, self._table_arrays = table, (R, meas)
        done = self._call(self._address, k, stop)
        if done < 0:
            raise RuntimeError(f"the interval kernel failed at interval {-1 - done}")
        ends = self._ends[:done].copy()
        nn = n * n
        return (ends[:, :n], ends[:, n:n + nn].reshape(done, n, n),
                ends[:, n + nn:].reshape(done, n, n), done)


class LinearisedRun:
    """A :class:`~symgbt.kernels.LinearisedKernel` and the compiled gain design of its
    intervals driven over runs of intervals by the C loop (see the module docstring).

    Parameters
    ----------
    kernel : tuple
        ``(library, name, function, inputs, outputs)`` of the kernel: its compiled
        library, symbol and function, and its input and output arrays in the function's
        order (kept alive here: the loop holds their addresses).
    gain : tuple
        The same of the gain design ``(x, u, K0, ...) -> (K, residual, minor)``: the
        Newton–Kleinman iterations from ``K0``, accepted where ``residual <= tol`` and
        ``minor > 0``.
    names : dict
        Which kernel arrays are ``x0, S0, L0, u, K, R, meas`` (inputs) and ``xe, Se, Le, h,
        cond`` and ``risk`` (outputs; ``risk`` None unless the verdict is the needed risk's).
    barrier : bool
        Whether the barrier condition is checked (else ``h`` alone).
    p_safe : float
        The risk bound (with ``risk``).
    tol : float
        The residual the gain design is accepted at.
    sensing : SensingRegions or None
        Where each interval's measurement is decided from its end; None: the kernel's own
        measurement throughout.
    """

    def __init__(self, kernel, gain, names, barrier, p_safe, tol, sensing=None):
        lib = _driver()
        if lib is None:
            raise RuntimeError("no C compiler for the run loop")
        self._call = lib.run_linearised
        kfn, kkeep = _function(*kernel)
        gfn, gkeep = _function(*gain)
        a = {nm: (None if v is None else v.ctypes.data) for nm, v in names.items()}
        gx, gu, gK0 = gain[3][:3]
        gK, gres, gminor = gain[4][:3]
        self.n, self.m = names["x0"].size, names["u"].size
        risk = names["risk"]
        checks = names["h"].size
        self._sensing = sensing
        regions = SensingRegions.none() if sensing is None else sensing.struct
        self._k = _Linearised(
            _Fn(*kfn), _Fn(*gfn),
            *(a[nm] for nm in ("x0", "S0", "L0", "u", "K", "R", "meas", "xe", "Se", "Le",
                               "h", "cond", "risk")),
            *(v.ctypes.data for v in (gx, gu, gK0, gK, gres, gminor)),
            self.n, self.m, names["R"].size, checks, 0 if risk is None else risk.size,
            int(bool(barrier)), float(p_safe), float(tol), regions, None, None, 0)
        keep = [kkeep, gkeep]
        self._gK0 = gK0
        self._address = ctypes.addressof(self._k)
        self._keep = keep
        self._room = 0
        self._grow(8)

    def _grow(self, k):
        """Room for runs of ``k`` intervals (as :meth:`KernelRun._grow`)."""
        self._room = max(k, 2 * self._room, 8)
        n, m = self.n, self.m
        self._U = np.zeros((self._room, m))
        self._ends = np.zeros((self._room, n + 2 * n * n + m * n))
        self._k.U, self._k.ends = self._U.ctypes.data, self._ends.ctypes.data

    @property
    def sensor(self):
        """The sensor of the kernel's measurement (None: not set by a run)."""
        v = int(self._k.sense.sensor)
        return None if v == -2 else v

    @sensor.setter
    def sensor(self, value):
        self._k.sense.sensor = -2 if value is None else int(value)

    def __call__(self, controls, K0):
        """Run ``controls`` from the belief in the kernel's inputs, the first interval's
        gain designed from ``K0``.

        Parameters
        ----------
        controls : ndarray, shape (k, m)
        K0 : ndarray, shape (m, n)
            The first gain design's warm start.

        Returns
        -------
        means : ndarray, shape (done, n)
        Sigma, Lambda : ndarray, shape (done, n, n)
        gains : ndarray, shape (done, m, n)
            The belief after each interval run to its end and its gain.
        done : int
            Those intervals.
        status : int
            0: every interval; 1: interval ``done`` fails the check (the kernel's outputs
            are its, its gain in the kernel's input); 2: its gain is not accepted (the
            inputs hold its start).

        Raises
        ------
        RuntimeError
            Where a compiled function fails.
        """
        k, n, m = len(controls), self.n, self.m
        if k > self._room:
            self._grow(k)
        self._U[:k] = controls
        self._gK0.reshape(n, m).T[...] = K0          # column-major (m, n)
        done = self._call(self._address, k)
        status = int(self._k.status)
        if status == 3:
            raise RuntimeError(f"a compiled function of the run failed at interval {done}")
        ends = self._ends[:done].copy()
        nn = n * n
        return (ends[:, :n], ends[:, n:n + nn].reshape(done, n, n),
                ends[:, n + nn:n + 2 * nn].reshape(done, n, n),
                ends[:, n + 2 * nn:].reshape(done, n, m).transpose(0, 2, 1), done, status)
