"""A CasADi SX function evaluated for several inputs at once: its algorithm emitted as C over
GCC's generic vectors, one lane per input, compiled with the machine's own vector
instructions.

CasADi's code generator writes the algorithm one scalar at a time; :func:`lane_function`
writes the same instructions, in the same order, on vectors of :data:`LANES` doubles, so
that one pass of the algorithm evaluates :data:`LANES` independent inputs (candidate
intervals of a planner) and every lane rounds exactly as the scalar code does: the same
IEEE operations (no fused multiply-adds, ``sqrt`` correctly rounded, C's ``fmax``/``fmin``
and comparisons lane by lane). Inputs are either *per lane* (arrays of shape
``(groups, nnz, LANES)``: lane ``l`` of group ``g`` reads ``a[g, :, l]``) or *shared* (every
lane reads the same array).
"""

from __future__ import annotations

import ctypes
import hashlib
import math
from pathlib import Path

import casadi as ca
import numpy as np

from ..errors import KernelCompileError
from ._compile import compiled_library, machine_isa, signature

__all__ = ["LANES", "LaneFunction", "lane_function"]

#: Inputs one pass of the algorithm evaluates side by side (four doubles: one 256-bit
#: register where the machine has them; GCC splits the vectors where it has not).
LANES = 4

#: Flags after the configured ones: the machine's own vector instructions, no fused
#: multiply-adds (every lane rounds as the scalar kernel, compiled without them, does) and no
#: ``errno`` from ``sqrt`` (so that it stays a vector instruction; the value is the same).
_NATIVE = ("-O2", "-march=native", "-ffp-contract=off", "-fno-math-errno")
#: Instructions per emitted C function (see :func:`lane_source`).
_PART = 300

_PRELUDE = r"""
#include <stdint.h>
#include <math.h>
typedef double vd __attribute__((vector_size(8 * LANES)));
typedef int64_t vi __attribute__((vector_size(8 * LANES)));
static const vd ONE = {%(ones)s};
#define EACH(e) vd r; for (int l = 0; l < LANES; l++) r[l] = e; return r;
#if defined(__AVX__) && LANES == 4   /* one instruction, correctly rounded as sqrt */
#include <immintrin.h>
static inline vd vsqrt(vd a) { return (vd)_mm256_sqrt_pd((__m256d)a); }
#else
static inline vd vsqrt(vd a) { EACH(sqrt(a[l])) }
#endif
/* the C library's functions lane by lane (the scalar code calls the same ones) */
#define LANEWISE1(f) static inline vd v_##f(vd a) { EACH(f(a[l])) }
#define LANEWISE2(f) static inline vd v_##f(vd a, vd b) { EACH(f(a[l], b[l])) }
%(lanewise)s
/* C's fmax/fmin: a NaN operand gives the other one */
#define PICK(m) return (vd)(((vi)a & (m)) | ((vi)b & ~(m)));
static inline vd vfmax(vd a, vd b) { vi m = (a > b) | (b != b); PICK(m) }
static inline vd vfmin(vd a, vd b) { vi m = (a < b) | (b != b); PICK(m) }
#define TRUTH(m) ((vd)((vi)ONE & (m)))
"""

# opcode -> C expression of the operands x, y (vectors)
_BINARY = {ca.OP_ADD: "{x}+{y}", ca.OP_SUB: "{x}-{y}", ca.OP_MUL: "{x}*{y}",
           ca.OP_DIV: "{x}/{y}", ca.OP_FMAX: "vfmax({x},{y})", ca.OP_FMIN: "vfmin({x},{y})",
           ca.OP_LT: "TRUTH({x}<{y})", ca.OP_LE: "TRUTH({x}<={y})",
           ca.OP_EQ: "TRUTH({x}=={y})", ca.OP_NE: "TRUTH({x}!={y})",
           ca.OP_IF_ELSE_ZERO: "(vd)((vi){y}&({x}!=0))",
           ca.OP_AND: "TRUTH(({x}!=0)&({y}!=0))", ca.OP_OR: "TRUTH(({x}!=0)|({y}!=0))"}
_UNARY = {ca.OP_ASSIGN: "{x}", ca.OP_NEG: "-{x}", ca.OP_SQ: "{x}*{x}", ca.OP_TWICE: "{x}+{x}",
          ca.OP_SQRT: "vsqrt({x})", ca.OP_NOT: "TRUTH({x}==0)"}
# the C library's functions, called lane by lane: opcode -> function
_LIBM1 = {ca.OP_EXP: "exp", ca.OP_LOG: "log", ca.OP_SIN: "sin", ca.OP_COS: "cos",
          ca.OP_TAN: "tan", ca.OP_ATAN: "atan", ca.OP_TANH: "tanh", ca.OP_ERF: "erf",
          ca.OP_FABS: "fabs", ca.OP_FLOOR: "floor", ca.OP_CEIL: "ceil"}
_LIBM2 = {ca.OP_POW: "pow", ca.OP_CONSTPOW: "pow", ca.OP_ATAN2: "atan2"}
_UNARY.update({op: f"v_{f}({{x}})" for op, f in _LIBM1.items()})
_BINARY.update({op: f"v_{f}({{x}},{{y}})" for op, f in _LIBM2.items()})
_LANEWISE = "".join(f"LANEWISE1({f})\n" for f in sorted(set(_LIBM1.values()))) + "".join(
    f"LANEWISE2({f})\n" for f in sorted(set(_LIBM2.values())))


def _literal(v):
    if math.isnan(v):
        return "NAN"
    if math.isinf(v):
        return "INFINITY" if v > 0 else "(-INFINITY)"
    return repr(float(v))


def lane_source(fn, name, per_lane):
    """The C text of ``fn`` (an SX function) over lane vectors: ``void name(int64_t groups,
    const double **arg, double **res)`` evaluates ``groups`` groups of :data:`LANES` inputs.

    Parameters
    ----------
    fn : casadi.Function
        An SX function (``fn.expand()`` of an MX one).
    name : str
        The C symbol.
    per_lane : sequence of bool
        For each input, whether it is per lane (else shared).

    Returns
    -------
    str
    """
    if not fn.is_a("SXFunction"):
        raise TypeError(f"lane_source needs an SX function; got a {fn.class_name()}.")
    nnz_in = [fn.nnz_in(i) for i in range(fn.n_in())]
    nnz_out = [fn.nnz_out(i) for i in range(fn.n_out())]
    body = []
    for k in range(fn.n_instructions()):
        op, o, a = fn.instruction_id(k), fn.instruction_output(k), fn.instruction_input(k)
        if op == ca.OP_INPUT:
            i, nz = a
            body.append((f"w[{o[0]}]=*(const vd*)(a{i}+{nz * LANES});", i, None) if per_lane[i]
                        else (f"w[{o[0]}]=(vd){{}}+a{i}[{nz}];", i, None))
        elif op == ca.OP_OUTPUT:
            i, nz = o
            body.append((f"*(vd*)(r{i}+{nz * LANES})=w[{a[0]}];", None, i))
        elif op == ca.OP_CONST:
            body.append((f"w[{o[0]}]=(vd){{}}+{_literal(fn.instruction_constant(k))};", None,
                         None))
        elif op in _BINARY:
            body.append((f"w[{o[0]}]=" + _BINARY[op].format(x=f"w[{a[0]}]", y=f"w[{a[1]}]")
                         + ";", None, None))
        elif op in _UNARY:
            body.append((f"w[{o[0]}]=" + _UNARY[op].format(x=f"w[{a[0]}]") + ";", None, None))
        else:
            raise NotImplementedError(f"lane_source: operation {op} of {fn.name()} has no "
                                      "lane form.")
    # the algorithm in parts of _PART instructions, each its own function over the work
    # vectors in memory: the compiler's register allocation grows faster than linearly with
    # a function's length (one function of 15 000 instructions: 12 s; parts: 4 s, as fast)
    parts = []
    for c in range(0, len(body), _PART):
        chunk = body[c:c + _PART]
        ins = sorted({i for _, i, _ in chunk if i is not None})
        outs = sorted({r for _, _, r in chunk if r is not None})
        head = "".join(f"  const double *a{i} = arg[{i}]"
                       + (f" + g * {nnz_in[i] * LANES}" if per_lane[i] else "") + ";\n"
                       for i in ins)
        head += "".join(f"  double *r{i} = res[{i}] + g * {nnz_out[i] * LANES};\n"
                        for i in outs)
        parts.append(f"static __attribute__((noinline)) void part{len(parts)}(vd *restrict w, "
                     "const double **arg, double **res, int64_t g) {\n" + head + "  "
                     + "\n  ".join(line for line, _, _ in chunk) + "\n}\n")
    calls = "".join(f"    part{j}(w, arg, res, g);\n" for j in range(len(parts)))
    ones = ", ".join(["1.0"] * LANES)
    n_in, n_out = max(fn.n_in(), 1), max(fn.n_out(), 1)
    prelude = _PRELUDE % {"ones": ones, "lanewise": _LANEWISE}
    return (f"#define LANES {LANES}\n" + prelude + "".join(parts)
            + f"void {name}(int64_t groups, const double **arg, double **res) {{\n"
            f"  vd w[{max(fn.sz_w(), 1)}];\n  for (int64_t g = 0; g < groups; g++) {{\n"
            + calls + "  }\n}\n"
            # steps: input i advances by in_step[i] doubles a step, or (chain[i] >= 0) reads
            # that output of the step before; output o advances by out_step[o]
            + f"void {name}_steps(int64_t steps, const int64_t *active, const double **arg,\n"
            "    double **res, const int64_t *in_step, const int64_t *chain,\n"
            "    const int64_t *out_step) {\n"
            f"  const double *a[{n_in}]; double *r[{n_out}];\n"
            "  for (int64_t s = 0; s < steps; s++) {\n"
            f"    for (int i = 0; i < {fn.n_in()}; i++)\n"
            "      a[i] = s > 0 && chain[i] >= 0 ? res[chain[i]] + (s - 1) * out_step[chain[i]]\n"
            "                                    : arg[i] + s * in_step[i];\n"
            f"    for (int o = 0; o < {fn.n_out()}; o++) r[o] = res[o] + s * out_step[o];\n"
            f"    {name}(active[s], a, r);\n  }}\n}}\n")


class LaneFunction:
    """A compiled :func:`lane_source`, called on arrays with one row per input.

    Parameters
    ----------
    library : ctypes.CDLL
        The compiled library.
    name : str
        The C symbol.
    fn : casadi.Function
        The SX function it evaluates (for the shapes).
    per_lane : sequence of bool
        Which inputs are per lane.
    """

    def __init__(self, library, name, fn, per_lane):
        self._steps = getattr(library, f"{name}_steps")
        self._steps.restype = None
        self._steps.argtypes = [ctypes.c_int64, ctypes.c_void_p,
                                ctypes.POINTER(ctypes.c_void_p),
                                ctypes.POINTER(ctypes.c_void_p)] + [ctypes.c_void_p] * 3
        self.per_lane = list(per_lane)
        self.nnz_in = [fn.nnz_in(i) for i in range(fn.n_in())]
        self.nnz_out = [fn.nnz_out(i) for i in range(fn.n_out())]

    def buffers(self, groups, steps=1, inputs=(), outputs=()):
        """Input and output arrays: per-lane inputs and every output of shape ``(groups,
        nnz, LANES)``, shared inputs ``(nnz,)``, 64-byte aligned.

        Parameters
        ----------
        groups : int
            Groups of :data:`LANES` lanes.
        steps : int
            The leading axis of the inputs and outputs listed (see :meth:`bind`).
        inputs, outputs : sequence of int
            Which inputs and outputs have it (indices; negative ones count from the end).

        Returns
        -------
        tuple of list of ndarray
        """
        inputs, outputs = {i % len(self.nnz_in) for i in inputs}, \
            {o % len(self.nnz_out) for o in outputs}
        ins = [_aligned(((steps,) if i in inputs else ())
                        + ((groups, k, LANES) if lane else (k,)))
               for i, (k, lane) in enumerate(zip(self.nnz_in, self.per_lane))]
        outs = [_aligned(((steps,) if o in outputs else ()) + (groups, k, LANES))
                for o, k in enumerate(self.nnz_out)]
        return ins, outs

    def bind(self, ins, outs, chain=None):
        """A callable ``f(active)`` evaluating the bound arrays over successive steps: step
        ``s`` evaluates the first ``active[s]`` groups (at most as many steps as the arrays
        hold).

        Parameters
        ----------
        ins, outs : list of ndarray
            As :meth:`buffers` lays them out, with an optional leading axis of steps: an
            input with one reads row ``s`` at step ``s``, an output with one records each
            step in its row ``s`` (one without is read, or overwritten, every step).
        chain : dict, optional
            ``{input: output}``: from the second step on, that input reads the output the
            step before recorded (an interval's end belief is the next one's start).
        """
        chain = chain or {}
        arg = (ctypes.c_void_p * len(ins))(*[a.ctypes.data for a in ins])
        res = (ctypes.c_void_p * len(outs))(*[a.ctypes.data for a in outs])
        in_step = np.array([a[0].size if a.ndim == (4 if lane else 2) else 0
                            for a, lane in zip(ins, self.per_lane)], dtype=np.int64)
        out_step = np.array([a[0].size if a.ndim == 4 else 0 for a in outs], dtype=np.int64)
        links = np.full(len(ins), -1, dtype=np.int64)
        for i, o in chain.items():
            o = o % len(outs)
            if self.nnz_in[i] != self.nnz_out[o] or not out_step[o]:
                raise ValueError(f"input {i} cannot read output {o}: it needs the same "
                                 "entries, recorded step by step.")
            links[i] = o
        # the groups of each step, copied into a buffer whose address is taken once
        steps = max([a.shape[0] for a, k in zip(ins, in_step) if k]
                    + [a.shape[0] for a, k in zip(outs, out_step) if k] + [1])
        groups = np.zeros(steps, dtype=np.int64)
        call, tables = self._steps, (groups, in_step, links, out_step)
        pointers = [t.ctypes.data for t in tables]

        def evaluate(active):
            groups[:len(active)] = active
            call(len(active), *pointers[:1], arg, res, *pointers[1:])
        evaluate.keep = (ins, outs, arg, res, tables)
        return evaluate


def _aligned(shape):
    """Zeros of ``shape``, 64-byte aligned (whole vectors load from any row)."""
    size = int(np.prod(shape))
    raw = np.zeros(size + 8)
    off = (-raw.ctypes.data % 64) // 8
    return raw[off:off + size].reshape(shape)


def lane_function(function, build, name, per_lane):
    """A function compiled for :data:`LANES` inputs at a time (:class:`LaneFunction`), or
    None without a compiler, a writable cache or an algorithm of lane operations.

    Parameters
    ----------
    function : casadi.Function
        The function (its inputs' and outputs' shapes; a compiled one will do).
    build : callable
        ``() -> casadi.Function``, its expression (an MX function is expanded to SX),
        called only when the cache has no lane form of it.
    name : str
        What the function is (its own signature: everything compiled into it); the cache
        entry adds the emitter's text, the flags and the processor.
    per_lane : sequence of bool
        For each input, whether it is per lane.

    Returns
    -------
    LaneFunction or None
    """
    spec = {"what": "lanes", "function": name, "per_lane": list(map(bool, per_lane)),
            "emitter": _EMITTER, "flags": list(_NATIVE), "isa": machine_isa()}

    def source():
        fn = build()
        return lane_source(fn if fn.is_a("SXFunction") else fn.expand(), "lanes", per_lane)

    try:
        lib = compiled_library(f"symgbt_lanes_{signature(spec)}", source, _NATIVE,
                               "a kernel over lanes")
    except (KernelCompileError, NotImplementedError):
        return None        # no -march=native, or an operation without a lane form
    return None if lib is None else LaneFunction(lib, "lanes", function, per_lane)


#: The emitter's own text, in the cache key (a change to it compiles anew).
_EMITTER = hashlib.sha256(Path(__file__).read_bytes()).hexdigest()[:16]
