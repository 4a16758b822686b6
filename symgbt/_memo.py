"""Results remembered by the content that decides them.

A sweep or a replanning loop builds the same model again and again: its flow tables, steady
states and steering tables are the same numbers each time. :class:`ContentMemo` keeps the
most recent results under a digest of their inputs (arrays by shape and bytes), so that the
second model with the same content costs a lookup. What it holds is shared: the arrays are
made read-only.
"""

from __future__ import annotations

import collections
import hashlib

import numpy as np

__all__ = ["ContentMemo", "frozen"]


class ContentMemo:
    """A least-recently-used map from content digests to results.

    Parameters
    ----------
    size : int
        How many results it keeps.
    """

    def __init__(self, size=64):
        self.size = size
        self._items = collections.OrderedDict()

    @staticmethod
    def key(*parts):
        """The digest of ``parts``: arrays by dtype, shape and bytes, anything else by its
        ``repr``."""
        h = hashlib.blake2b(digest_size=16)
        for p in parts:
            if isinstance(p, np.ndarray):
                a = np.ascontiguousarray(p)
                h.update(repr((a.dtype.str, a.shape)).encode())
                h.update(a.tobytes())
            else:
                h.update(repr(p).encode())
            h.update(b"|")
        return h.digest()

    def get(self, key):
        """The result stored under ``key``, or None."""
        hit = self._items.get(key)
        if hit is not None:
            self._items.move_to_end(key)
        return hit

    def put(self, key, value):
        """Store ``value`` under ``key`` (the oldest result goes when full); returns it."""
        self._items[key] = value
        if len(self._items) > self.size:
            self._items.popitem(last=False)
        return value

    def clear(self):
        """Forget everything."""
        self._items.clear()


def frozen(*arrays):
    """Make ``arrays`` read-only (results a memo shares); returns them."""
    for a in arrays:
        if isinstance(a, np.ndarray):
            a.flags.writeable = False
    return arrays
