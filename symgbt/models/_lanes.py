"""Several runs from one belief followed side by side in the interval kernel's lanes
(:meth:`symgbt.kernels.IntervalKernel.lanes`): the LTI models' :meth:`follow_many`.

Interval ``j`` of every run is one kernel call; each run's belief stays in its lane from one
interval to the next, and a run leaves when its intervals are done or one fails. Every lane
rounds as the kernel does, so each passage is the one :meth:`BeliefModel.follow` gives; the
constraint a failed interval violates is read from the kernel's own check of it.
"""

from __future__ import annotations

import numpy as np

from ..kernels.lanes import LANES
from ..kernels.runs import SensingRegions
from ._check import NO_GAIN, VALID, Passage

__all__ = ["follow_lanes", "noise_table"]


def follow_lanes(model, mean, Sigma, Lambda, runs, gains):
    """The passages of ``runs`` (each ``(k_i, m)`` controls, at most ``RUN_MAPS``) from one
    belief under ``gains`` (one each), as :meth:`BeliefModel.follow_many`."""
    out = [None] * len(runs)
    gains = np.asarray(gains, dtype=np.int64)
    for g in np.unique(gains):
        idx = np.flatnonzero(gains == g)
        for c in range(0, idx.size, _CHUNK):
            part = idx[c:c + _CHUNK]
            for r, passage in zip(part, _follow(model, mean, Sigma, Lambda,
                                                [runs[i] for i in part], int(g))):
                out[r] = passage
    return out


#: Runs followed side by side at most (more are followed in turns).
_CHUNK = 16 * LANES


def _follow(model, mean, Sigma, Lambda, runs, g):
    kernel = model._kernel
    model._load_gain(g)                # the lanes read the kernel's own gain buffers
    count = len(runs)
    groups = -(-count // LANES)
    rows = groups * LANES
    # the longest runs first: the groups still stepping are always the first ones
    order = sorted(range(count), key=lambda r: -len(runs[r]))
    lengths = np.zeros(rows, dtype=np.int64)             # (the padding lanes: none)
    lengths[:count] = [len(runs[r]) for r in order]
    k = int(lengths[0])
    lanes = _lanes(model, groups, k)
    m = model.system.n_controls
    U = np.zeros((k, rows, m))
    for pos, r in enumerate(order):
        U[:lengths[pos], pos] = runs[r]
    # each interval's measurement: a table of the sensors' R (and whether one measures)
    sensors = np.zeros((k, rows), dtype=np.int64)        # rows of the table (padding: 0)
    if model.sensing is None:                    # the kernel's own measurement throughout
        q = lanes.R.shape[-1]
        table_R, table_meas = kernel._R.reshape(1, q, q), kernel._meas.copy()
    else:                                        # sensor -1 (outside) is the table's row 0
        for pos in range(count):
            sensors[:lengths[pos], pos] = np.add(model._run_sensor_list(
                mean, U[:lengths[pos], pos].copy()), 1)
        table_R, table_meas = noise_table(model)
    p = table_R.shape[-1]
    lanes.u[:k, :groups] = U.reshape(k, groups, LANES, m)
    lanes.R[:k, :groups] = table_R[sensors].reshape(k, groups, LANES, p, p)
    lanes.measured[:k, :groups] = table_meas[sensors].reshape(k, groups, LANES)
    for a, v in zip((lanes.mean, lanes.Sigma, lanes.Lambda), (mean, Sigma, Lambda)):
        a[:groups] = v
    steps = np.arange(k)
    lanes.evaluate((lengths[::LANES][None, :] > steps[:, None]).sum(axis=1))
    # (copies: the outputs are overwritten by the next call)
    X, S, L = (np.swapaxes(e[:k, :groups].copy().reshape(k, rows, *e.shape[3:]), 0, 1)
               for e in (lanes.end_mean, lanes.end_Sigma, lanes.end_Lambda))
    bad = (lanes.violations[:k, :groups].reshape(k, rows) != 0.0) & \
        (steps[:, None] < lengths[None, :])
    done = lengths.copy()                        # each run's valid intervals
    failure = [None] * rows
    start = (mean, Sigma, Lambda)
    for pos in np.flatnonzero(bad.any(axis=0)):
        for j in np.flatnonzero(bad[:, pos]):    # the kernel's own check names the violation
            at = start if j == 0 else (X[pos, j - 1], S[pos, j - 1], L[pos, j - 1])
            v = model._check(*at, U[j, pos], g,
                             None if model.sensing is None else int(sensors[j, pos]) - 1)
            if v != VALID:
                failure[pos] = model._no_gain if v == NO_GAIN else model._failures[v]
                done[pos] = j
                break
    out = [None] * count
    for pos, r in enumerate(order):
        d = done[pos]
        out[r] = Passage([start, *zip(X[pos, :d], S[pos, :d], L[pos, :d])], failure[pos],
                         None, False)
    return out


def _lanes(model, groups, steps):
    """The model's kernel lanes (:meth:`_lanes_ok` made the first) with room for ``groups``
    groups of ``steps`` intervals, grown by doubling."""
    lanes = model._lanes
    if lanes.groups < groups or lanes.steps < steps:
        lanes = model._lanes = model._kernel.lanes(_room(lanes.groups, groups),
                                                   _room(lanes.steps, steps))
    return lanes


def _room(have, need):
    return have if have >= need else max(need, 2 * have)


def noise_table(model):
    """Each sensor's ``R`` laid out as the kernel reads it (column-major) and whether it
    measures, rows ``0 ..`` for sensor indices ``-1 ..`` (outside first). A sensor that
    does not measure keeps the system's ``R`` (the update is then not applied). Kept on the
    model (its sensing does not change)."""
    if model._noise_rows is None:
        model._noise_rows = _noise_rows(model)
    return model._noise_rows


def sensing_regions(model):
    """The model's sensing regions as the compiled run loops decide each interval's
    measurement from its end mean (:class:`symgbt.kernels.runs.SensingRegions`), or None
    without sensing. Kept on the model."""
    if model.sensing is None:
        return None
    if model._regions is None:
        model._regions = SensingRegions(list(model.system.position), model.sensing.faces(),
                                        noise_table(model))
    return model._regions


def _noise_rows(model):
    sensing = model.sensing
    R, meas = [], []
    for i in range(-1, len(sensing.regions)):
        Ri = sensing.noise(i)
        R.append((model.system.R if Ri is None else Ri).T)
        meas.append(0.0 if Ri is None else 1.0)
    return np.array(R), np.array(meas)
