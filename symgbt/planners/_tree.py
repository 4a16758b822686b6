"""Array storage of a belief tree and its Wasserstein-2 nearest neighbour.

Nodes live in a structure of arrays grown geometrically (doubling); removed nodes free
their slot for reuse. The nearest-neighbour query is one compiled pass over the stored
nodes (:func:`~symgbt.kernels.small.compiled_nearest_scan`; numpy's expression where a
mask restricts it, or without a C compiler: the same index).

The metric is the Wasserstein-2 distance between the node's state distribution
``N(x̄, Γ)`` and the sample ``N(s, S_s)``, both restricted to the sampled coordinates (the
positions, and the velocities where they are bounded). The sample covariance ``S_s`` is
fixed, so the covariance part of

    W2² = |x̄ − s|² + tr Γ + tr S_s − 2 tr (S_s^{1/2} Γ S_s^{1/2})^{1/2}

is a constant of each node, computed once when the node is added; with the default point
sample (``S_s = 0``) it is ``tr Γ``. A query is then ``base − 2 key·s + |s|²`` with
``base = |key|² + (that constant)`` stored per node, so the distance to every node costs a
few operations. Nodes that may not be expanded carry ``base = inf``.
"""

from __future__ import annotations

import numpy as np

from .._docs import shared
from ..kernels.small import compiled_best_within, compiled_nearest_scan
from ..models import BeliefMetric


class BeliefTree:
    """A tree of beliefs with their edges.

    Parameters
    ----------
    n, m : int
        State and control dimensions.
    max_steps : int
        Most intervals of one edge.
    key_index : array_like of int
        State indices the metric uses.
    sample_cov : ndarray, shape (ns, ns)
        Covariance of the samples (zeros for point samples).
    capacity : int
        Initial number of node slots.
    metric : BeliefMetric, optional
        The belief model's distance (:meth:`symgbt.models.BeliefModel.metric`);
        Wasserstein-2 over ``key_index`` by default.
    """

    _FIELDS = ("mean", "Sigma", "Lambda", "key", "base", "parent", "cost", "depth",
               "edge_u", "edge_k", "edge_g", "children", "alive", "active", "goal", "progress")

    def __init__(self, n, m, max_steps, key_index, sample_cov, capacity=256, metric=None):
        self.n, self.m, self.max_steps = n, m, max_steps
        self.key_index = np.asarray(key_index, dtype=int)
        self.metric = BeliefMetric(key_index, sample_cov) if metric is None else metric
        self.sample_cov = self.metric.sample_cov
        self._constant = self.metric.constant
        self._heading = getattr(self.metric, "heading", None) is not None
        self.size = 0          # high-water mark of used slots
        self.n_alive = 0
        self.n_added = 0
        self._free = []
        self._allocate(capacity)

    # ---------------------------------------------------------------- storage
    def _allocate(self, cap):
        n, m, k, ns = self.n, self.m, self.max_steps, self.key_index.shape[0]
        new = {
            "mean": np.zeros((cap, n)),
            "Sigma": np.zeros((cap, n, n)),
            "Lambda": np.zeros((cap, n, n)),
            "key": np.zeros((cap, ns)),
            "base": np.full(cap, np.inf),
            "parent": np.full(cap, -1, dtype=np.int64),
            "cost": np.full(cap, np.inf),
            "depth": np.zeros(cap, dtype=np.int64),
            "edge_u": np.zeros((cap, k, m)),
            "edge_k": np.zeros(cap, dtype=np.int64),
            "edge_g": np.zeros(cap, dtype=np.int64),
            "children": np.zeros(cap, dtype=np.int64),
            "alive": np.zeros(cap, dtype=bool),
            "active": np.zeros(cap, dtype=bool),
            "goal": np.zeros(cap, dtype=bool),
            "progress": np.zeros(cap, dtype=np.int64),
        }
        for name, arr in new.items():
            old = getattr(self, name, None)
            if old is not None:
                arr[: old.shape[0]] = old
            setattr(self, name, arr)
        self.capacity = cap

    @shared
    def covariance_constant(self, Sigma, Lambda):
        """The covariance part of the metric between a node and the sample distribution.

        {node_covariances}
        """
        return self.metric.constant(Sigma, Lambda)

    def add(self, parent, mean, Sigma, Lambda, cost, controls, gain=0, progress=0):
        """Add a node; returns its index.

        Parameters
        ----------
        parent : int
            Parent index (-1 for the root).
        mean : ndarray, shape (n,)
            Mean.
        Sigma, Lambda : ndarray, shape (n, n)
            Covariances (after the update at the node's measurement time).
        cost : float
            Cost from the root.
        controls : ndarray, shape (k, m)
            Nominal controls of the edge from the parent (``k = 0`` for the root).
        gain : int
            The index of the edge's feedback gain.
        progress : int
            The task's progress at the node.

        Returns
        -------
        int
        """
        if self._free:
            i = self._free.pop()
        else:
            if self.size == self.capacity:
                self._allocate(2 * self.capacity)
            i = self.size
            self.size += 1
        self.mean[i] = mean
        self.Sigma[i] = Sigma
        self.Lambda[i] = Lambda
        key = mean[self.key_index]
        self.key[i] = key
        self.base[i] = key @ key + self._constant(Sigma, Lambda)
        self.parent[i] = parent
        self.cost[i] = cost
        k = len(controls)
        self.edge_k[i] = k
        self.edge_u[i, :k] = controls
        self.edge_g[i] = gain
        self.progress[i] = progress
        self.children[i] = 0
        self.alive[i] = self.active[i] = True
        self.goal[i] = False
        if parent >= 0:
            self.children[parent] += 1
            self.depth[i] = self.depth[parent] + k
        else:
            self.depth[i] = 0
        self.n_alive += 1
        self.n_added += 1
        return i

    @shared
    def deactivate(self, i):
        """Keep node ``i`` in the tree but never select it for expansion again.

        {node}
        """
        self.active[i] = False
        self.base[i] = np.inf

    @shared
    def mark_goal(self, i):
        """Mark node ``i`` as reaching the goal; it is not expanded further.

        {node}
        """
        self.goal[i] = True
        self.deactivate(i)

    @shared
    def remove(self, i):
        """Remove node ``i`` (a leaf) and free its slot.

        {node}
        """
        if self.children[i]:
            raise ValueError(f"only leaves can be removed; node {i} has children.")
        self.alive[i] = self.active[i] = False
        self.base[i] = np.inf
        p = self.parent[i]
        if p >= 0:
            self.children[p] -= 1
        self.parent[i] = -1
        self._free.append(i)
        self.n_alive -= 1

    # ---------------------------------------------------------------- queries
    @shared
    def distances2(self, sample_key, turn=True):
        """``W2²`` from every slot to the sample (``inf`` for inactive and free slots), with
        the metric's turn toward the sample where it has one (:meth:`BeliefMetric.adjust`).

        {sample_key}
        turn : bool
            Whether to add the metric's turn (off: ``W2²`` alone).

        Returns
        -------
        ndarray, shape (size,)
        """
        return self._rows2(slice(0, self.size), sample_key, turn)

    def _rows2(self, rows, sample_key, turn):
        """:meth:`distances2` of the slots ``rows`` (a slice): each row's value by
        elementwise operations (a matrix-vector product's rounding may depend on a row's
        position in the block), which the compiled scan of :meth:`nearest` repeats."""
        key = self.key[rows]
        dot = key[:, 0] * sample_key[0]
        for j in range(1, key.shape[1]):
            dot += key[:, j] * sample_key[j]
        d2 = self.base[rows] - 2.0 * dot + sample_key @ sample_key
        if self._heading and turn:
            return self.metric.adjust(d2, self.key[rows], self.mean[rows], sample_key)
        return d2

    @shared
    def distance2(self, i, sample_key):
        """The squared distance of node ``i`` to the sample, as :meth:`distances2` has it
        (with the metric's turn): a float.

        {node}
        sample_key : ndarray, shape (ns,)
            Sampled mean.
        """
        return float(self._rows2(slice(i, i + 1), sample_key, True)[0])

    @shared
    def nearest(self, sample_key, mask=None):
        """Index of the active node nearest to the sample (under the metric's turn where it
        has one: :meth:`BeliefMetric.nearest`).

        {sample_key}
        {slots_mask}
        """
        if mask is None and (scan := compiled_nearest_scan()) is not None:
            return scan(self.size, self.base, self.key, self.mean, sample_key,
                        self.metric.heading if self._heading else None)
        d2 = self._masked2(sample_key, mask)
        if not self._heading:
            return int(np.argmin(d2))
        return self.metric.nearest(d2, self.key, self.mean, sample_key)

    @shared
    def best_within(self, sample_key, r2, mask=None):
        """SST's selection: the active node of least cost within ``W2² ≤ r2`` of the sample
        (the first of equal costs), else the nearest by ``W2`` alone.

        {sample_key}
        r2 : float
            The squared radius.
        {slots_mask}
        """
        if mask is None and (best := compiled_best_within()) is not None:
            return best(self.size, self.base, self.key, self.cost, sample_key, r2)
        d2 = self._masked2(sample_key, mask)
        near = d2 <= r2
        if near.any():
            return int(np.argmin(np.where(near, self.cost[: self.size], np.inf)))
        return int(np.argmin(d2))

    def _masked2(self, sample_key, mask):
        """``W2²`` of every slot (:meth:`distances2` without the turn), ``inf`` outside
        ``mask``."""
        d2 = self.distances2(sample_key, turn=False)
        return d2 if mask is None else np.where(mask, d2, np.inf)

    @shared
    def path(self, i):
        """Node indices from the root to ``i``.

        {node}

        Returns
        -------
        list of int
        """
        out = []
        while i >= 0:
            out.append(int(i))
            i = self.parent[i]
        return out[::-1]

    @shared
    def controls_to(self, i):
        """The nominal controls from the root to node ``i``, shape (k, m).

        {node}

        Returns
        -------
        ndarray
        """
        return self.edges_to(i)[0]

    @shared
    def edges_to(self, i):
        """The nominal control and the gain index of every interval from the root to ``i``.

        {node}

        Returns
        -------
        controls : ndarray, shape (k, m)
        gains : ndarray of int, shape (k,)
        """
        nodes = self.path(i)[1:]
        if not nodes:
            return np.zeros((0, self.m)), np.zeros(0, dtype=np.int64)
        k = self.edge_k[nodes]
        return (np.concatenate([self.edge_u[j, : self.edge_k[j]] for j in nodes]),
                np.repeat(self.edge_g[nodes], k))

    @property
    def nbytes(self):
        """Bytes held by the node arrays."""
        return int(sum(getattr(self, f).nbytes for f in self._FIELDS))

    def __len__(self):
        return self.n_alive
