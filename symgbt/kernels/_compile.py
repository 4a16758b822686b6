"""Code generation's last step and the compiled functions' cache: CasADi functions compiled
to C with the machine's compiler, cached on disk by a signature of what they compute, bound
to preallocated arrays, or run on CasADi's SX virtual machine without a compiler.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import json
import logging
import os
import platform
import shutil
import subprocess
import tempfile
import warnings
from pathlib import Path

import casadi as ca

from .. import _cache
from .._version import __version__
from ..errors import ArgumentError, KernelCompileError

__all__ = ["bind_buffers", "cache_dir", "compiled_function", "compiled_library",
           "machine_isa", "signature", "KERNEL_SOURCES"]

log = logging.getLogger("symgbt")

# The generated expressions are written by these modules: their text is part of every
# compiled function's signature, so that no library built from other code is ever loaded.
# (The rollout loop is C text of its own, its signature that text.)
_HERE = Path(__file__).parent
KERNEL_SOURCES = hashlib.sha256(b"".join(
    p.read_bytes() for p in [*sorted(q for q in _HERE.glob("*.py") if q.name != "rollout.py"),
                             *sorted((_HERE.parent / "dynamics").glob("*.py")),
                             _HERE.parent / "barriers.py", _HERE.parent / "constraints.py"]
)).hexdigest()[:16]
_WARNED_NO_CC = False


def cache_dir():
    """Directory compiled kernels are written to: ``$SYMGBT_CACHE_DIR`` or the user cache
    directory (a private temporary one, with a warning, when that cannot be written).

    Returns
    -------
    Path
    """
    return _cache.cache_dir()


def _cflags():
    return os.environ.get("SYMGBT_CFLAGS", "-O2").split()


def _find_compiler():
    cc = os.environ.get("CC", "gcc")
    return shutil.which(cc) or (shutil.which("cc") if "CC" not in os.environ else None)


def _compile(functions, name, cc, out):
    """Generate C for ``functions`` and compile it with ``cc`` into the library ``out``."""
    with tempfile.TemporaryDirectory(prefix="symgbt-") as tmp:
        cg = ca.CodeGenerator(f"{name}.c", {"with_header": False})
        for f in functions:
            cg.add(f)
        cg.generate(tmp + os.sep)
        _build(cc, Path(tmp) / f"{name}.c", out)


def _build(cc, source, out, extra=(), what="the interval kernel"):
    """Compile the C file ``source`` (``what`` it is, for the error) with ``cc`` and the
    flags ``extra`` after the configured ones into the shared library ``out``."""
    cmd = [cc, *_cflags(), *extra, "-fPIC", "-shared", str(source), "-o", str(out), "-lm"]
    try:
        res = subprocess.run(cmd, capture_output=True, text=True)
    except OSError as exc:
        raise KernelCompileError(f"the C compiler {cc!r} could not be run ({exc}); set CC "
                                 "to a working compiler.") from None
    if res.returncode != 0:
        first = next((ln for ln in res.stderr.splitlines() if "error" in ln.lower()),
                     res.stderr.strip().splitlines()[0] if res.stderr.strip() else "")
        raise KernelCompileError(
            f"compiling {what} with {cc!r} failed (exit {res.returncode})"
            + (f": {first.strip()}" if first else "") + "; set CC to a working compiler.",
            details=f"{' '.join(cmd)}\n{res.stderr}")


def compiled_library(name, source, extra=(), what="a compiled loop"):
    """The C text ``source`` compiled into the cache as ``name`` and loaded with ctypes, or
    None without a compiler or a writable cache (the caller runs its numpy path).

    Parameters
    ----------
    name : str
        The cache entry (a signature of the source and everything compiled in, the flags
        ``extra`` too).
    source : str or callable
        The C translation unit (or a function that writes it, called only when the cache
        has no such entry).
    extra : sequence of str
        Flags after the configured ones.
    what : str
        What the source is, for a compiler's error.

    Returns
    -------
    ctypes.CDLL or None
    """
    so = _cache.lookup(name)
    if so is None:
        cc = _find_compiler()
        if cc is None:
            return None
        with _cache.building(name):
            so = _cache.lookup(name)
            if so is None:
                def write(out):
                    with tempfile.TemporaryDirectory(prefix="symgbt-") as tmp:
                        c = Path(tmp) / f"{name}.c"
                        c.write_text(source() if callable(source) else source)
                        _build(cc, c, out, extra, what)
                so = _cache.store(name, write)
        if so is None:
            return None
        log.info("compiled %s", so)
    return ctypes.CDLL(str(so))


def bind_buffers(function, inputs, outputs):
    """Bind preallocated arrays to a CasADi function's inputs and outputs (in order).

    Parameters
    ----------
    function : casadi.Function
        The function.
    inputs, outputs : sequence of ndarray
        Contiguous arrays holding each argument's and result's non-zeros (column-major).
        The buffer holds their addresses, not the arrays: the caller keeps them alive as
        long as it calls (an array freed before is memory the call then writes into).

    Returns
    -------
    buffer : casadi.FunctionBuffer
        Keep it alive while calling.
    evaluate : callable
        Evaluates the function on the bound arrays, in place.
    """
    for a in (*inputs, *outputs):
        if not a.flags.c_contiguous:    # a reshaped copy would be bound, not the array
            raise ValueError("buffers must be contiguous arrays; got a strided view.")
    buf, evaluate = function.buffer()
    for i, a in enumerate(inputs):
        buf.set_arg(i, memoryview(a.reshape(-1)))
    for i, a in enumerate(outputs):
        buf.set_res(i, memoryview(a.reshape(-1)))
    return buf, evaluate


def compiled_function(name, build, backend="auto"):
    """A CasADi function compiled to C and loaded from the disk cache (or built by
    ``build()`` and compiled now), else, without a compiler, ``build()`` itself on the SX
    virtual machine (one warning).

    Parameters
    ----------
    name : str
        The cache entry (a signature of everything compiled in).
    build : callable
        ``build() -> casadi.Function`` named ``name``.
    backend : {"auto", "jit", "sx"}
        As for :class:`IntervalKernel`.

    Returns
    -------
    function : casadi.Function
    backend : str
        ``"jit"`` or ``"sx"``.
    library : Path or None
    """
    if backend == "sx":
        return build(), "sx", None
    so = _cache.lookup(name)
    if so is not None:
        return ca.external(name, str(so)), "jit", so
    # one process compiles an entry while the others wait for it (parallel tests, sweeps)
    with _cache.building(name):
        so = _cache.lookup(name)
        if so is not None:
            return ca.external(name, str(so)), "jit", so
        return _compiled(name, build(), backend)


def _compiled(name, fn, backend):
    """``fn`` compiled into the cache and loaded, or on the SX VM without a compiler."""
    global _WARNED_NO_CC
    cc = _find_compiler()
    if cc is None and backend == "jit":
        raise ArgumentError("backend='jit' needs a C compiler (set CC); none was found.",
                            "backend")
    so = None if cc is None else _cache.store(name, lambda out: _compile([fn], name, cc, out))
    if so is not None:
        log.info("compiled %s", so)
        return ca.external(name, str(so)), "jit", so
    if backend == "auto" and not _WARNED_NO_CC:
        why = ("no C compiler found" if cc is None
               else "no directory could be written for the compiled function")
        warnings.warn(f"{why}: compiled functions run on CasADi's SX virtual machine "
                      "(slower); set CC to a compiler and SYMGBT_CACHE_DIR to a writable "
                      "directory to compile them.", RuntimeWarning, stacklevel=4)
        _WARNED_NO_CC = True
    return fn, "sx", None


@functools.cache
def machine_isa():
    """What the machine's instruction set is, for libraries compiled for it
    (``-march=native``): the processor's model and feature flags where the system says
    them, else the platform's description (read once per process).

    Returns
    -------
    str
    """
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        text = ""
    lines = [ln for ln in text.splitlines()
             if ln.split(":")[0].strip() in ("model name", "flags", "Features", "CPU part")]
    ident = "\n".join(dict.fromkeys(lines)) or f"{platform.machine()} {platform.processor()}"
    return hashlib.sha256(ident.encode()).hexdigest()[:16]


def signature(spec):
    """A short hash of a JSON-able specification with the kernel sources and versions (the
    cache key of a compiled function).

    Parameters
    ----------
    spec : dict
        What is compiled in.

    Returns
    -------
    str
    """
    full = dict(spec, version=__version__, sources=KERNEL_SOURCES, casadi=ca.__version__,
                cflags=_cflags())
    return hashlib.sha256(json.dumps(full, sort_keys=True).encode()).hexdigest()[:16]
