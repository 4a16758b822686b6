"""Compiled tests on a few small arrays, where numpy's per-call cost is most of the time:
the Loewner order for ``d ≤ 2`` (:func:`symgbt.models.loewner_orders`) with RRBT's dominance
test at every arrival, SST's nearest witness for 2-D sampled coordinates (the
Wasserstein-2 distance with :func:`symgbt.belief.bures2`'s closed form), the belief tree's
nearest-node and selection scans, and the verdict of a failed interval's grid
(:func:`symgbt.models.grid_verdict`, which names the constraint of every rejected edge).

The C follows the numpy arithmetic operation by operation (the difference, the largest
absolute entries, the closed-form extreme eigenvalues ``mid ∓ hypot((a − c)/2, b)`` with the
C library's ``hypot``, as numpy's; the traces and products in numpy's order of summation),
without fused multiply-adds, so both give the same verdicts bit for bit.
"""

from __future__ import annotations

import ctypes

import numpy as np

from ..errors import KernelCompileError
from ._compile import compiled_library, signature

__all__ = ["compiled_best_within", "compiled_dominance", "compiled_grid_verdict",
           "compiled_loewner",
           "compiled_nearest_scan", "compiled_nearest_turn", "compiled_nearest_witness"]

_SOURCE = r"""
#include <math.h>
#include <stdint.h>
/* For each of r matrices covs[i] (d x d, d <= 2) against cov (its own when cov_step = d*d,
   one for all when 0): whether covs[i] >= cov and <= cov in the Loewner order, to the
   tolerance tol * max(max|covs[i]|, 1, max|cov|). */
static void order1(int64_t d, const double *A, const double *B, double tol, uint8_t *over,
                   uint8_t *under) {
  double amax = 0.0, bmax = 0.0, dmax = 0.0, D[4];
  for (int64_t j = 0; j < d * d; j++) {
    D[j] = A[j] - B[j];
    amax = fmax(amax, fabs(A[j]));
    bmax = fmax(bmax, fabs(B[j]));
    dmax = fmax(dmax, fabs(D[j]));
  }
  const double big = tol * fmax(amax, fmax(1.0, bmax));
  const int same = (double)d * dmax <= big;
  double lo, hi;
  if (d == 1) {
    lo = hi = D[0];
  } else {
    const double a = D[0], c = D[3], b = 0.5 * (D[1] + D[2]);
    const double mid = 0.5 * (a + c), rad = hypot(0.5 * (a - c), b);
    lo = mid - rad;
    hi = mid + rad;
  }
  *over = same | (lo >= -big);
  *under = same | (hi <= big);
}

void loewner(int64_t r, int64_t d, const double *covs, const double *cov, int64_t cov_step,
             double tol, uint8_t *over, uint8_t *under) {
  for (int64_t i = 0; i < r; i++)
    order1(d, covs + i * d * d, cov + i * cov_step, tol, over + i, under + i);
}

/* Bry and Roy's dominance between a new belief (S, L, cost) and the nodes here[0..k) of a
   tree (Sigma, Lambda: (.., d, d), costs) comparable where same[i]: 1 when a node dominates
   it (c_i <= cost, Sigma_i <= S, Lambda_i <= L), else 0 with beaten[i] = 1 for the nodes
   it dominates (cost <= c_i, Sigma_i >= S, Lambda_i >= L). */
/* numpy's maximum(x, 0): NaN stays NaN */
static double max0(double x) { return x != x ? x : (x > 0.0 ? x : 0.0); }

/* The witness nearest (W2) to the belief N(key, cov) among count witnesses (keys: (count, 2),
   covs: (count, 2, 2)), or -1 when none is within W2^2 <= r2: |dkey|^2 first (a safe
   pre-filter), then the Bures part by the 2 x 2 closed form. */
int64_t nearest2(int64_t count, const double *keys, const double *covs, const double *key,
                 const double *cov, double r2) {
  const double trc = cov[0] + cov[3], detc = cov[0] * cov[3] - cov[1] * cov[2];
  int64_t best = -1;
  double low = 0.0;
  for (int64_t i = 0; i < count; i++) {
    const double d0 = keys[2 * i] - key[0], d1 = keys[2 * i + 1] - key[1];
    const double d2 = d0 * d0 + d1 * d1;
    if (!(d2 <= r2)) continue;
    const double *c = covs + 4 * i;
    const double tr = (c[0] + c[3]) + trc;
    const double trX = (c[0] * cov[0] + c[1] * cov[2]) + (c[2] * cov[1] + c[3] * cov[3]);
    const double det = c[0] * c[3] - c[1] * c[2];
    const double root = sqrt(max0(trX + 2.0 * sqrt(max0(det * detc))));
    const double w2 = d2 + max0(tr - 2.0 * root);
    if (w2 != w2) return -1;              /* numpy's argmin takes the first NaN */
    if (best < 0 || w2 < low) { best = i; low = w2; }
  }
  return best >= 0 && low <= r2 ? best : -1;
}

/* numpy's remainder(a, b) (npy_divmod's modulus) */
static double remainder_np(double a, double b) {
  double mod = fmod(a, b);
  if (mod) {
    if ((b < 0) != (mod < 0)) mod += b;
  } else {
    mod = copysign(0.0, b);
  }
  return mod;
}

/* Row i's W2^2 to the sample s as BeliefTree._rows2 computes it: base_i - 2 (k_i . s) + ss,
   the dot product k_0 s_0 + k_1 s_1 + ... summed in that order (keys: ns doubles a row). */
static double row2(const double *base, const double *keys, int64_t ns, const double *s,
                   double ss, int64_t i) {
  const double *k = keys + i * ns;
  double dot = k[0] * s[0];
  for (int64_t j = 1; j < ns; j++) dot += k[j] * s[j];
  return base[i] - 2.0 * dot + ss;
}

/* The first index of the least row2 over count rows: numpy's argmin over
   BeliefTree.distances2 (the first NaN is the answer; all infinite: 0). */
int64_t nearest_scan(int64_t count, const double *base, const double *keys, int64_t ns,
                     const double *s, double ss) {
  int64_t best = 0;
  double low = INFINITY;
  for (int64_t i = 0; i < count; i++) {
    const double v = row2(base, keys, ns, s, ss, i);
    if (!(v >= low)) {                      /* less, or NaN */
      if (v != v) return i;
      best = i;
      low = v;
    }
  }
  return best;
}

/* SST's selection: the first index of the least of m_i = (row2_i <= r2 ? cost_i : inf) when
   some row2_i <= r2, else the first index of the least row2 (numpy's argmin of
   where(d2 <= r2, cost, inf), or of d2; the first NaN is the answer of either). */
int64_t best_within(int64_t count, const double *base, const double *keys, int64_t ns,
                    const double *s, double ss, const double *cost, double r2) {
  int64_t near = 0, best = 0, within = 0, nan_d = -1, nan_m = -1;
  double low_d = INFINITY, low_m = INFINITY;
  for (int64_t i = 0; i < count; i++) {
    const double v = row2(base, keys, ns, s, ss, i);
    if (nan_d < 0 && !(v >= low_d)) {
      if (v != v) nan_d = i;
      else { near = i; low_d = v; }
    }
    if (v <= r2) {
      within = 1;
      const double m = cost[i];
      if (nan_m < 0 && !(m >= low_m)) {
        if (m != m) nan_m = i;
        else { best = i; low_m = m; }
      }
    }
  }
  if (within) return nan_m >= 0 ? nan_m : best;
  return nan_d >= 0 ? nan_d : near;
}

/* The node nearest a sample s under W2 with the turn toward it: the first index of the least
   (sqrt(max(d2[i], 0)) + rho |wrap(atan2(s1 - y_i, s0 - x_i) - theta_i)|)^2, wrap(a) =
   remainder(a + pi, 2 pi) - pi, in numpy's operations (keys (x_i, y_i) every key_step
   doubles, headings every theta_step; without d2, d2[i] is row2 of base and keys, key_step
   = ns). A node whose w^2 = sqrt(max(d2, 0))^2 alone exceeds the least so far is passed
   over (the turn only adds to w, and rounding keeps the order); the first NaN is the
   answer, as numpy's argmin has it (of the nodes not passed over: for finite headings the
   same). */
int64_t nearest_turn(int64_t count, const double *d2, const double *keys, int64_t key_step,
                     const double *theta, int64_t theta_step, const double *s, double rho,
                     const double *base, double ss) {
  const double pi = 3.141592653589793, two_pi = 2.0 * 3.141592653589793;
  int64_t best = -1;
  double low = 0.0;
  for (int64_t i = 0; i < count; i++) {
    const double w = sqrt(max0(d2 ? d2[i] : row2(base, keys, key_step, s, ss, i)));
    if (best >= 0 && w * w > low) continue;
    const double dx = s[0] - keys[i * key_step], dy = s[1] - keys[i * key_step + 1];
    const double turn = fabs(remainder_np(atan2(dy, dx) - theta[i * theta_step] + pi,
                                          two_pi) - pi);
    const double x = w + rho * turn, v = x * x;
    if (v != v) return i;
    if (best < 0 || v < low) { best = i; low = v; }
  }
  return best;
}

/* grid_verdict's barrier verdict over count = N M values of h and cond (C order, M a row):
   the constraint (flat index mod M) of the first value with h < 0 or cond < 0 (cond only
   when barrier), -1 when every value is >= 0; with a NaN and no negative value 0, as
   numpy's argmax of an all-false mask after a NaN minimum. */
int64_t grid_first_bad(int64_t count, int64_t M, const double *h, const double *cond,
                       int64_t barrier) {
  int nan = 0;
  for (int64_t i = 0; i < count; i++) {
    const double a = h[i], b = barrier ? cond[i] : 0.0;
    if (a < 0.0 || b < 0.0) return i % M;
    if (!(a >= 0.0) || !(b >= 0.0)) nan = 1;
  }
  return nan ? 0 : -1;
}

int dominance(int64_t k, int64_t d, const int64_t *here, const double *Sigma,
              const double *Lambda, const double *costs, const uint8_t *same,
              const double *S, const double *L, double cost, double tol, uint8_t *beaten) {
  uint8_t os, us, ol, ul;
  for (int64_t i = 0; i < k; i++) {
    const int64_t j = here[i];
    order1(d, Sigma + j * d * d, S, tol, &os, &us);
    order1(d, Lambda + j * d * d, L, tol, &ol, &ul);
    if (costs[j] <= cost && us && ul && same[i]) return 1;
    beaten[i] = cost <= costs[j] && os && ol && same[i];
  }
  return 0;
}
"""

_LIB = []


def _library():
    if not _LIB:
        try:
            lib = compiled_library("symgbt_loewner_" + signature({"source": _SOURCE}),
                                   _SOURCE, ("-ffp-contract=off",), "the Loewner order")
        except KernelCompileError:
            lib = None
        _LIB.append(None if lib is None else (_bind_loewner(lib), _bind_dominance(lib),
                                              _bind_nearest(lib), _bind_turn(lib),
                                              _bind_scan(lib), _bind_grid(lib)))
    return _LIB[0]


def compiled_loewner():
    """``f(covs, cov, tol) -> (over, under)`` for arrays ``covs`` (r, d, d) and ``cov``
    (d, d) or (r, d, d), ``d ≤ 2``; or None without a C compiler."""
    lib = _library()
    return None if lib is None else lib[0]


def compiled_dominance():
    """``f(here, Sigma, Lambda, costs, same, S, L, cost, tol) -> None or beaten``: whether
    one of the nodes ``here`` (indices into the arrays ``Sigma``, ``Lambda`` (N, d, d),
    ``d ≤ 2``, and ``costs`` (N,)), comparable where ``same``, dominates the belief ``(S, L)``
    of cost ``cost`` (then None), else the nodes it dominates (their indices). Bry and Roy's
    partial order of :mod:`symgbt.planners.rrbt` with :func:`compiled_loewner`'s order; None
    without a C compiler."""
    lib = _library()
    return None if lib is None else lib[1]


def compiled_nearest_witness():
    """``f(keys, covs, count, key, cov, r2) -> int``: the index of the witness nearest (W2)
    to ``N(key, cov)`` among the first ``count`` of ``keys`` (N, 2) and ``covs`` (N, 2, 2),
    or -1 beyond ``W2² = r2`` (SST's :meth:`nearest`, its numpy verdicts bit for bit); None
    without a C compiler."""
    lib = _library()
    return None if lib is None else lib[2]


def compiled_nearest_turn():
    """``f(d2, keys, means, angle, sample, rho) -> int``: the index of the least ``(W2 +
    ρ|φ|)²`` over the rows of ``d2`` (``W2²``, (r,)), ``keys`` (r, ≥ 2: the first two sampled
    coordinates) and ``means`` (r, n: the heading in column ``angle``), ``φ`` the turn toward
    the 2-D ``sample`` (:meth:`symgbt.models.BeliefMetric.nearest`, numpy's index bit for
    bit); None without a C compiler."""
    lib = _library()
    return None if lib is None else lib[3]


def compiled_nearest_scan():
    """``f(count, base, keys, means, sample, heading=None) -> int``: the first ``count`` rows'
    nearest to ``sample`` as :meth:`symgbt.planners.BeliefTree.nearest` has it without a mask
    (``base − 2 key·s + |s|²``, the tree's own expression, and with ``heading = (i, ρ)`` the
    turn of :func:`compiled_nearest_turn`), in one pass over the rows: the same index as
    numpy's argmin; None without a C compiler."""
    lib = _library()
    return None if lib is None else lib[4][0]


def compiled_best_within():
    """``f(count, base, keys, costs, sample, r2) -> int``: SST's selection over the first
    ``count`` rows, the node of least cost within ``W2² ≤ r2`` of ``sample`` (the tree's own
    distances, as :func:`compiled_nearest_scan`), else the nearest
    (:meth:`symgbt.planners.BeliefTree.best_within`, numpy's index); None without a C
    compiler."""
    lib = _library()
    return None if lib is None else lib[4][1]


def compiled_grid_verdict():
    """``f(h, cond, barrier) -> int``: :func:`symgbt.models.grid_verdict`'s verdict without a
    risk (``-1``, or the constraint violated at the first grid point that fails) for
    C-contiguous float arrays ``h`` and ``cond`` (N, M), the same integer as numpy's; None
    without a C compiler."""
    lib = _library()
    return None if lib is None else lib[5]


class _Addresses:
    """Arrays' addresses, taken once per array (an array's address costs more than the
    order of a few matrices): the arrays are kept, so an address stays valid."""

    def __init__(self):
        self._seen = {}

    def __call__(self, a):
        hit = self._seen.get(id(a))
        if hit is None or hit[0] is not a:
            if len(self._seen) >= 8:
                self._seen.clear()
            hit = self._seen[id(a)] = (a, a.ctypes.data)
        return hit[1]


class _Scratch:
    """Buffers the arguments are copied into, with their addresses taken once; ``make(size)``
    gives them for ``size`` rows, grown by doubling."""

    def __init__(self, make):
        self._make, self.size = make, 0

    def __call__(self, rows):
        """``(buffers, addresses)`` with room for ``rows``."""
        if self.size < rows:
            self.size = max(rows, 2 * self.size, 16)
            self.bufs = self._make(self.size)
            self.ptrs = [b.ctypes.data for b in self.bufs]
        return self.bufs, self.ptrs


def _bind_loewner(lib):
    call = lib.loewner
    call.restype = None
    p = ctypes.c_void_p
    call.argtypes = [ctypes.c_int64, ctypes.c_int64, p, p, ctypes.c_int64, ctypes.c_double,
                     p, p]
    scratch = _Scratch(lambda size: (np.empty(4 * size), np.empty(4 * size),
                                     np.empty(size, dtype=bool), np.empty(size, dtype=bool)))

    def loewner(covs, cov, tol):
        r, d = covs.shape[0], covs.shape[-1]
        (A, B, over, under), ptrs = scratch(r)
        dd = d * d
        own = cov.ndim == 3
        A[:r * dd], B[:r * dd if own else dd] = covs.reshape(-1), cov.reshape(-1)
        call(r, d, ptrs[0], ptrs[1], dd if own else 0, tol, ptrs[2], ptrs[3])
        return over[:r].copy(), under[:r].copy()
    return loewner


def _bind_dominance(lib):
    call = lib.dominance
    call.restype = ctypes.c_int
    p = ctypes.c_void_p
    call.argtypes = [ctypes.c_int64, ctypes.c_int64, p, p, p, p, p, p, p, ctypes.c_double,
                     ctypes.c_double, p]
    address = _Addresses()
    scratch = _Scratch(lambda size: (np.empty(size, dtype=np.int64), np.empty(size, dtype=bool),
                                     np.empty(size, dtype=bool), np.empty(4), np.empty(4)))

    def dominance(here, Sigma, Lambda, costs, same, S, L, cost, tol):
        k, d = len(here), S.shape[-1]
        (idx, ok, beaten, s, l), ptrs = scratch(k)
        idx[:k], ok[:k] = here, same
        s[:d * d], l[:d * d] = S.reshape(-1), L.reshape(-1)
        if call(k, d, ptrs[0], address(Sigma), address(Lambda), address(costs), ptrs[1],
                ptrs[3], ptrs[4], cost, tol, ptrs[2]):
            return None
        return idx[:k][beaten[:k]].tolist()
    return dominance


def _bind_nearest(lib):
    call = lib.nearest2
    call.restype = ctypes.c_int64
    p = ctypes.c_void_p
    call.argtypes = [ctypes.c_int64, p, p, p, p, ctypes.c_double]
    address = _Addresses()
    query = np.empty(6)                  # key (2) and cov (4), by one address
    pk, pc = query.ctypes.data, query[2:].ctypes.data

    def nearest(keys, covs, count, key, cov, r2):
        query[:2], query[2:] = key, cov.reshape(-1)
        return int(call(count, address(keys), address(covs), pk, pc, r2))
    return nearest


def _bind_turn(lib):
    call = lib.nearest_turn
    call.restype = ctypes.c_int64
    p = ctypes.c_void_p
    call.argtypes = [ctypes.c_int64, p, p, ctypes.c_int64, p, ctypes.c_int64, p,
                     ctypes.c_double, p, ctypes.c_double]
    address = _Addresses()
    sample = np.empty(2)
    ps = sample.ctypes.data

    def nearest(d2, keys, means, angle, key, rho):
        if not (d2.flags.c_contiguous and keys.strides[1] == 8 and means.strides[1] == 8):
            raise ValueError("nearest_turn needs contiguous d2 and rows of keys and means.")
        sample[:] = key[:2]
        return int(call(d2.shape[0], d2.ctypes.data, address(keys), keys.strides[0] // 8,
                        address(means) + 8 * angle, means.strides[0] // 8, ps, rho, None,
                        0.0))
    return nearest


def _bind_scan(lib):
    plain, turn = lib.nearest_scan, lib.nearest_turn
    plain.restype = ctypes.c_int64
    p = ctypes.c_void_p
    plain.argtypes = [ctypes.c_int64, p, p, ctypes.c_int64, p, ctypes.c_double]
    address = _Addresses()
    sample = np.empty(8)
    ps = sample.ctypes.data

    within = lib.best_within
    within.restype = ctypes.c_int64
    within.argtypes = [ctypes.c_int64, p, p, ctypes.c_int64, p, ctypes.c_double, p,
                       ctypes.c_double]

    def best(count, base, keys, costs, key, r2):
        if not (keys.flags.c_contiguous and base.flags.c_contiguous and
                costs.flags.c_contiguous and keys.shape[1] <= sample.size):
            raise ValueError("best_within needs contiguous base, keys and costs.")
        ns = keys.shape[1]
        sample[:ns] = key
        return int(within(count, address(base), address(keys), ns, ps, float(key @ key),
                          address(costs), r2))

    def nearest(count, base, keys, means, key, heading=None):
        ns = keys.shape[1]
        if not (keys.flags.c_contiguous and means.flags.c_contiguous and
                base.flags.c_contiguous and ns <= sample.size):
            raise ValueError("nearest_scan needs contiguous base, keys and means.")
        sample[:ns] = key
        ss = float(key @ key)
        if heading is None:
            return int(plain(count, address(base), address(keys), ns, ps, ss))
        angle, rho = heading
        return int(turn(count, None, address(keys), ns, address(means) + 8 * angle,
                        means.shape[1], ps, rho, address(base), ss))
    return nearest, best


def _bind_grid(lib):
    call = lib.grid_first_bad
    call.restype = ctypes.c_int64
    p = ctypes.c_void_p
    call.argtypes = [ctypes.c_int64, ctypes.c_int64, p, p, ctypes.c_int64]
    address = _Addresses()

    def verdict(h, cond, barrier):
        if not barrier:  # the conditions are not read (and may be None)
            cond = h
        if not (h.flags.c_contiguous and cond.flags.c_contiguous and h.dtype == np.float64
                and cond.dtype == np.float64 and h.shape == cond.shape and h.ndim == 2):
            raise ValueError("grid_verdict needs C-contiguous float arrays h and cond of one "
                             "(N, M) shape.")
        return int(call(h.size, h.shape[1], address(h), address(cond), 1 if barrier else 0))
    return verdict
