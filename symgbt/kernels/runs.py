"""Consecutive intervals of a compiled interval kernel in one call: a C loop over the
kernel's own compiled function (:meth:`symgbt.kernels.IntervalKernel.run`).

A planner's edge is a run of up to ``max_steps`` intervals, each one's end belief the next
one's start. The loop here calls the kernel's symbol with the kernel's own input and output
arrays, so every interval is the computation a single call makes, bit for bit, and the
copies between intervals are ``memcpy`` of those arrays (per interval 9.9 µs against 11.7
µs called one by one for env4's double integrator, ``benchmarks/bench_kernel.py``).
"""

from __future__ import annotations

import ctypes

import numpy as np

from ._compile import compiled_library, signature

__all__ = ["KernelRun"]

_SOURCE = r"""
#include <stdint.h>
#include <string.h>
typedef long long casadi_int;
typedef int (*kernel_fn)(const double **arg, double **res, casadi_int *iw, double *w, int mem);

/* A compiled interval kernel: its function, its argument and result arrays and work, where
   its belief, control and measurement inputs and its end-belief and violation outputs are
   (n states, m controls, pp entries of R), and a run's controls U, measurement rows (NULL:
   the kernel's own throughout) with their table (Rtab: pp doubles a row, meastab: 1 where
   it measures) and the record of its ends (each row n + 2 n n doubles: mean, Sigma,
   Lambda). */
typedef struct {
  void *f;
  const double **arg;
  double **res;
  casadi_int *iw;
  double *w;
  double *x0, *S0, *L0, *u, *R, *meas;
  const double *xe, *Se, *Le, *viol;
  int64_t n, m, pp;
  const double *U;
  const int64_t *rows;
  const double *Rtab, *meastab;
  double *ends;
} Kernel;

/* Intervals 0 .. count-1 from the belief in the kernel's inputs, each interval's end the
   next one's start, interval i under the control U[i] (and the measurement of row rows[i]),
   each end recorded. With stop the run ends at the first interval whose violation count is
   not 0 (its outputs stay in the kernel's, its start in the inputs). Returns the intervals
   recorded, or -1 - i when the kernel's function failed at interval i. */
int64_t run(const Kernel *k, int64_t count, int stop) {
  const kernel_fn f = (kernel_fn)k->f;
  const size_t n = (size_t)k->n, nn = n * n, row = n + 2 * nn;
  for (int64_t i = 0; i < count; i++) {
    memcpy(k->u, k->U + i * k->m, (size_t)k->m * sizeof(double));
    if (k->rows) {
      memcpy(k->R, k->Rtab + k->rows[i] * k->pp, (size_t)k->pp * sizeof(double));
      k->meas[0] = k->meastab[k->rows[i]];
    }
    if (f(k->arg, k->res, k->iw, k->w, 0)) return -1 - i;
    if (stop && k->viol[0] != 0.0) return i;
    double *e = k->ends + i * row;
    memcpy(e, k->xe, n * sizeof(double));
    memcpy(e + n, k->Se, nn * sizeof(double));
    memcpy(e + n + nn, k->Le, nn * sizeof(double));
    memcpy(k->x0, k->xe, n * sizeof(double));
    memcpy(k->S0, k->Se, nn * sizeof(double));
    memcpy(k->L0, k->Le, nn * sizeof(double));
  }
  return count;
}
"""

_P = ctypes.c_void_p


class _Kernel(ctypes.Structure):
    _fields_ = [("f", _P), ("arg", _P), ("res", _P), ("iw", _P), ("w", _P),
                ("x0", _P), ("S0", _P), ("L0", _P), ("u", _P), ("R", _P), ("meas", _P),
                ("xe", _P), ("Se", _P), ("Le", _P), ("viol", _P),
                ("n", ctypes.c_int64), ("m", ctypes.c_int64), ("pp", ctypes.c_int64),
                ("U", _P), ("rows", _P), ("Rtab", _P), ("meastab", _P), ("ends", _P)]


_LIBRARY = []


def _driver():
    """The compiled loop (once per process), or None without a compiler."""
    if not _LIBRARY:
        lib = compiled_library("symgbt_runs_" + signature({"what": "runs", "source": _SOURCE}),
                               _SOURCE, (), "the kernel's run loop")
        if lib is not None:
            lib.run.restype = ctypes.c_int64
            lib.run.argtypes = [_P, ctypes.c_int64, ctypes.c_int]
        _LIBRARY.append(lib)
    return _LIBRARY[0]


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
        fn = ctypes.cast(ctypes.CDLL(str(library))[name], _P).value
        arg = (_P * max(function.sz_arg(), len(inputs)))(*[a.ctypes.data for a in inputs])
        res = (_P * max(function.sz_res(), len(outputs)))(*[a.ctypes.data for a in outputs])
        iw = np.zeros(max(function.sz_iw(), 1), dtype=np.int64)
        w = np.zeros(max(function.sz_w(), 1))
        x0, S0, L0 = belief
        R, meas = measurement
        xe, Se, Le, viol = ends
        self.n, self.m = x0.size, control.size
        self._kernel = k = _Kernel(fn, ctypes.addressof(arg), ctypes.addressof(res),
                                   iw.ctypes.data, w.ctypes.data, *(a.ctypes.data for a in (
                                       x0, S0, L0, control, R, meas, xe, Se, Le, viol)),
                                   self.n, self.m, R.size)
        self._address = ctypes.addressof(k)
        self._keep = (inputs, outputs, arg, res, iw, w)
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

    def __call__(self, controls, rows=None, table=None, stop=True):
        """Run ``controls`` (see :meth:`symgbt.kernels.IntervalKernel.run`)."""
        k, n = len(controls), self.n
        if k > self._room:
            self._grow(k)
        self._U[:k] = controls
        kern = self._kernel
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
