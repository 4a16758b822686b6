import numpy as np

import symgbt as sg


def triple_integrator(dt=0.5):
    """A 3-state chain observed through its first state only (C != I, n = 3)."""
    A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, -0.5]])
    B = np.array([[0.0], [0.0], [1.0]])
    return sg.LinearSystem(A, B, np.eye(3), 0.05 * np.eye(3), [[1.0, 0.0, 0.0]], [[0.1]], dt,
                           position=(0,))


def assert_same_passage(fast, slow):
    """Two :class:`~symgbt.models.Passage` of the same intervals agree to the bit: as many
    valid intervals, the same failure, every belief equal."""
    assert fast.done == slow.done and (fast.failure is None) == (slow.failure is None)
    if fast.failure is not None:
        assert fast.failure.index == slow.failure.index
    for x, y in zip(fast.beliefs, slow.beliefs):
        for a, c in zip(x, y):
            np.testing.assert_array_equal(a, c)
