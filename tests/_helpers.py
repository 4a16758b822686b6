import numpy as np

import symgbt as sg


def triple_integrator(dt=0.5):
    """A 3-state chain observed through its first state only (C != I, n = 3)."""
    A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, -0.5]])
    B = np.array([[0.0], [0.0], [1.0]])
    return sg.LinearSystem(A, B, np.eye(3), 0.05 * np.eye(3), [[1.0, 0.0, 0.0]], [[0.1]], dt,
                           position=(0,))
