"""The disk cache of compiled kernels: verified entries, atomic writes, and fallbacks.

An entry is ``NAME.so`` with a sidecar ``NAME.so.sha256`` holding its size and SHA-256,
written after the library. A library is loaded only when the sidecar matches it, so a
truncated, empty or half-written file is rebuilt, never loaded (``dlopen`` of a truncated
library can kill the process with a bus error). Both files are written under a temporary
name in the cache directory itself and moved into place with ``os.replace`` (atomic, and on
the same filesystem, so a temporary directory on another device does not matter);
concurrent writers each write their own temporary file. When the configured directory
(``$SYMGBT_CACHE_DIR`` or the user cache directory) cannot be created or written, a private
temporary directory serves for the rest of the process, with one warning; when nothing can
be written, the caller runs without a compiled library.
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
import os
import tempfile
import warnings
from pathlib import Path

try:
    import fcntl
except ImportError:  # not POSIX: no lock, the atomic writes alone
    fcntl = None

log = logging.getLogger("symgbt")

_FALLBACKS = {}        # configured directory -> the private one that replaced it


def configured_dir():
    """``$SYMGBT_CACHE_DIR``, else the user cache directory (not created here)."""
    env = os.environ.get("SYMGBT_CACHE_DIR")
    if env:
        return Path(env)
    import platformdirs

    return Path(platformdirs.user_cache_dir("symgbt")) / "kernels"


def cache_dir():
    """The directory compiled kernels are written to (created; a private one as fallback)."""
    path = configured_dir()
    if path not in _FALLBACKS and _writable(path):
        return path
    return _fallback(path, "is not writable")


def lookup(name):
    """The verified library ``name.so`` in the configured or fallback directory, or None.

    A library whose sidecar is missing or does not match is removed when possible.
    """
    for d in _dirs():
        so = d / f"{name}.so"
        if not so.exists():
            continue
        if _verified(so):
            return so
        if _sidecar(so).exists():
            log.warning("discarding the damaged cached kernel %s (it does not match its "
                        "checksum)", so)
        else:  # written before checksums, or its writer stopped in between
            log.info("rebuilding the cached kernel %s, which has no checksum", so)
        for p in (so, _sidecar(so)):
            try:
                p.unlink()
            except OSError:
                pass
    return None


@contextlib.contextmanager
def building(name):
    """Hold the entry ``name`` while it is built: an exclusive lock on ``.locks/name`` in the
    cache directory (kept, empty), so that concurrent processes compile an entry once (the
    others wait, then find it). Without a lockable directory it holds nothing (each process
    may then build the entry; the atomic writes keep that safe).

    Parameters
    ----------
    name : str
        The entry's name.
    """
    handle = None
    if fcntl is not None:
        try:
            locks = cache_dir() / ".locks"
            locks.mkdir(exist_ok=True)
            handle = open(locks / name, "a")  # noqa: SIM115
            fcntl.flock(handle, fcntl.LOCK_EX)
        except OSError:
            if handle is not None:
                handle.close()
            handle = None
    try:
        yield
    finally:
        if handle is not None:
            fcntl.flock(handle, fcntl.LOCK_UN)
            handle.close()


def store(name, write):
    """Write ``name.so`` by ``write(path)`` (a compiler invocation) and record its checksum.

    Parameters
    ----------
    name : str
        The entry's name.
    write : callable
        ``write(path)`` writes the library at ``path``.

    Returns
    -------
    Path or None
        The library, or None when no directory can be written.
    """
    d = cache_dir()
    while True:
        try:
            return _store_in(d, name, write)
        except OSError as exc:
            if d in _FALLBACKS.values():
                log.warning("no writable kernel cache (%s); running without one", exc)
                return None
            d = _fallback(configured_dir(), f"could not be written ({exc})")


# --------------------------------------------------------------------------- internals
def _dirs():
    path = configured_dir()
    return [path] + ([_FALLBACKS[path]] if path in _FALLBACKS else [])


def _store_in(d, name, write):
    so = d / f"{name}.so"
    tmp = _temporary(d, f"{name}.so")
    try:
        write(tmp)
        digest = _digest(tmp)
        os.replace(tmp, so)          # atomic, and on the cache's own filesystem
    finally:
        if tmp.exists():
            tmp.unlink()
    side = _temporary(d, f"{name}.so.sha256")
    side.write_text(digest)
    os.replace(side, _sidecar(so))
    return so


def _sidecar(so):
    return so.with_name(so.name + ".sha256")


def _digest(path):
    data = Path(path).read_bytes()
    return f"{len(data)} {hashlib.sha256(data).hexdigest()}\n"


def _verified(so):
    try:
        want = _sidecar(so).read_text()
        if int(want.split()[0]) != so.stat().st_size:
            return False
        return _digest(so) == want
    except (OSError, ValueError, IndexError):
        return False


def _temporary(directory, name):
    fd, path = tempfile.mkstemp(prefix=f".{name}.", suffix=".tmp", dir=directory)
    os.close(fd)
    return Path(path)


def _writable(path):
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = _temporary(path, "probe")
        probe.unlink()
        return True
    except OSError:
        return False


def _fallback(path, why):
    """The private directory that replaces ``path`` for this process (one warning)."""
    if path not in _FALLBACKS:
        _FALLBACKS[path] = Path(tempfile.mkdtemp(prefix="symgbt-kernels-"))
        warnings.warn(f"the kernel cache {str(path)!r} {why}; compiled kernels go to "
                      f"{str(_FALLBACKS[path])!r} for this process (set SYMGBT_CACHE_DIR to a "
                      "writable directory to keep them).", RuntimeWarning, stacklevel=4)
    return _FALLBACKS[path]
