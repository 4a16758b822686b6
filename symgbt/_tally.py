"""What the Monte Carlo counts while a closed loop runs, and the normals it draws.

:func:`symgbt.montecarlo.evaluate` runs a model's closed loop (:mod:`symgbt.models`) on
chunks of rollouts: each chunk's seed blocks draw their standard normals from their own
streams (:class:`_BlockStreams`), and the loop reports every fine step to the tally
(:class:`_Tally`), which counts violations, outcomes and moments for the report.
"""

from __future__ import annotations

import numpy as np

__all__ = []


class _BlockStreams:
    """Standard normals for a chunk of rollouts, each block of rows from its own stream."""

    def __init__(self, streams, sizes):
        self.streams, self.sizes = streams, sizes
        self.rows = sum(sizes)
        self._buffers = {}

    def normal(self, cols):
        """``(rows, cols)`` standard normals, each block's rows drawn from its stream.

        The array is a buffer that the next call with the same ``cols`` overwrites.
        """
        out = self._buffers.get(cols)
        if out is None:
            out = self._buffers[cols] = np.empty((self.rows, cols))
        i = 0
        for rng, k in zip(self.streams, self.sizes):
            rng.standard_normal(out=out[i:i + k])
            i += k
        return out

    def normal_steps(self, steps, cols):
        """``steps`` calls of :meth:`normal` at once, ``(steps, rows, cols)``: each block's
        stream fills its ``(steps, k, cols)`` in one draw, in the same order (C order: step
        after step), so the numbers are those of the calls one by one."""
        out = np.empty((steps, self.rows, cols))
        i = 0
        for rng, k in zip(self.streams, self.sizes):
            out[:, i:i + k] = rng.standard_normal((steps, k, cols))
            i += k
        return out

    def split(self, parts):
        """The chunk's seed blocks in at most ``parts`` runs of consecutive blocks with
        about equal rows, each a :class:`_BlockStreams` of its own (the rows in order)."""
        groups = [g for g in np.array_split(np.arange(len(self.sizes)), parts) if len(g)]
        return [_BlockStreams([self.streams[i] for i in g], [self.sizes[i] for i in g])
                for g in groups]

    def interval_layout(self, steps, n, p):
        """Where each row's normals lie in the buffer :meth:`interval_normals` fills: the
        offsets of a row's first process normal, between its steps' normals and of its
        measurement normals (int64 arrays, one entry per row)."""
        zproc, zstride, zmeas = (np.empty(self.rows, dtype=np.int64) for _ in range(3))
        start = row = 0
        for k in self.sizes:
            local = np.arange(k)
            zproc[row:row + k] = start + local * n
            zstride[row:row + k] = k * n
            zmeas[row:row + k] = start + steps * k * n + local * p
            start += k * (steps * n + p)
            row += k
        self._interval = np.empty(start)
        return zproc, zstride, zmeas

    def interval_normals(self):
        """One interval's normals for every row, in the layout of :meth:`interval_layout`:
        each block's stream draws its ``steps`` process normals then its measurement
        normals in one call, the numbers of ``normal_steps(steps, n)`` then ``normal(p)``.
        The buffer is overwritten by the next call."""
        out, i = self._interval, 0
        for rng, k in zip(self.streams, self.sizes):
            size = out.size * k // self.rows
            rng.standard_normal(out=out[i:i + size])
            i += size
        return out


class _Tally:
    """What the Monte Carlo counts while a closed loop runs (the loop calls ``begin``,
    ``record``, ``moments`` and ``finish``; :class:`symgbt.models.ClosedLoop`)."""

    def __init__(self, problem, loop, n_samples, model):
        self.problem, self.loop = problem, loop
        self.constraints = problem.constraints
        self.kinds = [k for k in dict.fromkeys(self.constraints.kinds)]
        self.task = problem.task
        self.position = list(problem.system.position)
        n, steps, G = problem.system.n_states, loop.steps, len(loop.grid)
        d = len(self.position)
        self.acc = {
            "state": np.zeros(steps + 1, dtype=np.int64),
            **{k: np.zeros(steps + 1, dtype=np.int64) for k in self.kinds},
            "success": 0, "free": 0, "goal": 0, "ctrl_ok": 0,
            "sx": np.zeros((G, n)), "sxx": np.zeros((G, n, n)),
            "se": np.zeros((G, n)), "see": np.zeros((G, n, n)),
            "sd": np.zeros((G, n)), "sdd": np.zeros((G, n, n)),
            "samples": np.zeros((n_samples, steps + 1, d)), "kept": 0,
        }
        self.keep = 0
        self.n_samples = n_samples
        # a task with constraints of its own: the atoms the plan needs at each fine step
        self.needed, self.witnesses = {}, None
        if self.task.dense:
            needed, self.witnesses, h = self.task.requirements(model, loop.plan)
            r = int(round(h / loop.step))
            for j, atoms in needed.items():
                rows = [(self.task.regions[a.name], a.inside) for a in sorted(atoms, key=str)]
                for i in range(j * r, min((j + 1) * r, steps + 1)):
                    self.needed[i] = rows
            self.acc["task"] = np.zeros(steps + 1, dtype=np.int64)
            self.acc["with_task"] = np.zeros(steps + 1, dtype=np.int64)

    def begin(self, rows):
        """A chunk of ``rows`` rollouts starts (the first ones keep their positions while
        fewer than ``n_samples`` are kept)."""
        self.keep = max(0, min(self.n_samples - self.acc["kept"], rows))
        self.bad_state = np.zeros(rows, dtype=bool)
        self.bad_ctrl = np.zeros(rows, dtype=bool)
        self.g = 0
        self._window = self.task.horizon
        self._trail = []

    def record(self, i, x, ctrl_bad):
        """Count the violations of the rollouts' states ``x`` and controls at fine step
        ``i`` and mark the rollouts that violated."""
        self.record_steps(i, x[None], np.asarray(ctrl_bad)[None])

    def record_steps(self, i, X, ctrl_bad):
        """:meth:`record` of the fine steps ``i, i + 1, …`` at once: states ``X`` of shape
        ``(steps, rows, n)``, ``ctrl_bad`` ``(steps, rows)``."""
        steps, rows, n = X.shape
        st = np.zeros((steps, rows), dtype=bool)
        counts = {}
        for kind, hit in self.constraints.state_violations(X.reshape(-1, n)).items():
            hit = hit.reshape(steps, rows)
            counts[kind] = np.count_nonzero(hit, axis=1)
            st |= hit
        ctrl_bad = np.broadcast_to(ctrl_bad, st.shape)
        bad = st.any(axis=0).view(np.uint8) | (ctrl_bad.any(axis=0).view(np.uint8) << 1)
        r = self.position_rows(rows)
        self.record_counted(i, counts, np.count_nonzero(st, axis=1),
                            np.count_nonzero(ctrl_bad, axis=1), bad,
                            X[:, :r][:, :, self.position],
                            (st, ctrl_bad) if self.needs_flags else None)

    def position_rows(self, rows):
        """How many of a chunk's first rows :meth:`record_counted` needs the positions of:
        all with a task read at every step, else those kept for plotting."""
        return rows if "task" in self.acc or self._window is None else self.keep

    @property
    def needs_flags(self):
        """Whether :meth:`record_counted` needs every rollout's violations at every step (a
        task with constraints of its own counts them with its own)."""
        return "task" in self.acc

    def record_counted(self, i, counts, state, control, bad, positions, flags=None):
        """What :meth:`record_steps` records, from the violations already counted (the
        compiled rollout loop counts them itself).

        Parameters
        ----------
        i : int
            The first fine step.
        counts : dict of str to ndarray of int, shape (steps,)
            Rollouts violating each kind of state constraint at each step.
        state, control : ndarray of int, shape (steps,)
            Rollouts violating some state constraint, their control set, at each step.
        bad : ndarray of uint8, shape (rows,)
            Each rollout's violations over these steps (bit 0: a state constraint, bit 1:
            the control).
        positions : ndarray, shape (steps, r, d)
            The positions of the first ``r = position_rows(rows)`` rollouts.
        flags : tuple of ndarray of bool, shape (steps, rows), optional
            ``(state, control)`` violations of every rollout at every step, when
            :attr:`needs_flags`.
        """
        acc = self.acc
        steps = len(state)
        at = slice(i, i + steps)
        for kind, c in counts.items():
            acc[kind][at] += c
        acc["state"][at] += state
        acc["control"][at] += control
        if "task" in acc:
            st, ctrl_bad = flags
            for j in range(steps):
                fail = np.zeros(st.shape[1], dtype=bool)
                p = positions[j]
                for region, inside in self.needed.get(i + j, ()):
                    within = np.all(p @ region.H.T <= region.g, axis=1)
                    fail |= ~within if inside else within
                acc["task"][i + j] += np.count_nonzero(fail)
                acc["with_task"][i + j] += np.count_nonzero(fail | st[j] | ctrl_bad[j])
        self.bad_state |= (bad & 1).view(bool)
        self.bad_ctrl |= (bad >> 1).view(bool)
        keep = self.keep
        if keep:
            acc["samples"][acc["kept"]:acc["kept"] + keep, at] = \
                positions[:, :keep].transpose(1, 0, 2)
        if self._window is None:           # (a copy: the compiled loop reuses its buffer)
            self._trail.extend(np.array(positions))

    def add_moments(self, S1, S2):
        """:meth:`moments` of the next belief grid points from their sums: ``S1`` of shape
        ``(g, 3, n)`` (the sums of x, e and d), ``S2`` ``(g, 3, n, n)`` (of their outer
        products)."""
        acc, g = self.acc, self.g
        at = slice(g, g + S1.shape[0])
        for j, key in enumerate("xed"):
            acc["s" + key][at] += S1[:, j]
            acc["s" + key + key][at] += S2[:, j]
        self.g += S1.shape[0]

    def moments(self, x, e, d):
        """Add the state's, the estimation error's and the estimate's deviation's moments at
        the next belief grid point."""
        acc, g = self.acc, self.g
        for key, v in (("x", x), ("e", e), ("d", d)):
            acc["s" + key][g] += v.sum(axis=0)
            acc["s" + key + key][g] += v.T @ v
        self.g += 1

    def finish(self, x):
        """The outcome of the rollouts with final states ``x``."""
        acc = self.acc
        if self._window is None:
            positions = np.stack(self._trail, axis=1)
        else:
            positions = x[:, self.position][:, None]
        done = self.task.satisfied(positions, self.loop.step)
        acc["success"] += int(np.count_nonzero(~self.bad_state & ~self.bad_ctrl & done))
        acc["free"] += int(np.count_nonzero(~self.bad_state))
        acc["goal"] += int(np.count_nonzero(done))
        acc["ctrl_ok"] += int(np.count_nonzero(~self.bad_ctrl))
        acc["kept"] += self.keep
        self._trail = []
