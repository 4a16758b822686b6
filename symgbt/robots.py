"""The built-in robots: nonlinear systems with their noises and LQR weights
(:func:`unicycle`, :func:`kinematic_car`, :func:`fixed_wing`; :data:`ROBOTS` by name)."""

from __future__ import annotations

import casadi as ca
import numpy as np

from ._validation import as_positive
from .systems import NonlinearSystem

__all__ = ["unicycle", "kinematic_car", "fixed_wing", "ROBOTS"]


def _diag(name, value, default, n):
    """An ``(n, n)`` matrix given as itself, its diagonal or a scalar ``q`` (``q I``); None is
    the default (None for no default)."""
    value = default if value is None else value
    if value is None:
        return None
    if np.ndim(value) == 0:
        return as_positive(name, value) * np.eye(n)
    if np.ndim(value) == 1:
        value = np.diag(np.asarray(value, dtype=float))
    return value


def unicycle(dt=0.5, process_noise=None, measurement_noise=None, Qx=None, Ru=None):
    """The unicycle: state ``(x, y, θ)``, control ``(v, ω)``, ``ẋ = v cos θ``,
    ``ẏ = v sin θ``, ``θ̇ = ω``.

    Suite defaults: ``Δt = 0.5``, ``G = I₃``, ``Q = diag(0.1, 0.1, 0.01)``, full-state
    measurement ``C = I₃`` with ``R = diag(0.1, 0.1, 0.01)``; the linearisation is checked
    at ``u_ref = (1, 0)`` (a unicycle at rest cannot move sideways).

    Parameters
    ----------
    dt : float
        Measurement interval.
    process_noise : array_like, optional
        ``Q``, a (3, 3) matrix or its diagonal.
    measurement_noise : array_like, optional
        ``R``, a (3, 3) matrix or its diagonal.
    Qx, Ru : array_like, optional
        LQR weights of the per-interval gains (matrices or diagonals); identities by default.

    Returns
    -------
    NonlinearSystem
    """
    def f(x, u):
        return ca.vertcat(u[0] * ca.cos(x[2]), u[0] * ca.sin(x[2]), u[1])

    return NonlinearSystem(f, 3, 2, np.eye(3), _diag("process_noise", process_noise,
                                                      [0.1, 0.1, 0.01], 3),
                           C=np.eye(3), R=_diag("measurement_noise", measurement_noise,
                                                [0.1, 0.1, 0.01], 3),
                           dt=dt, position=(0, 1), angles=(2,), u_ref=(1.0, 0.0),
                           Qx=_diag("Qx", Qx, None, 3), Ru=_diag("Ru", Ru, None, 2),
                           name="unicycle")


def kinematic_car(wheelbase=2.0, dt=0.5, process_noise=None, measurement_noise=None, Qx=None,
                  Ru=None):
    """The kinematic car (bicycle model): state ``(x, y, θ)``, control ``(v, φ)`` (speed,
    steering angle), ``θ̇ = v tan φ / L`` with wheelbase ``L``.

    Defaults as for :func:`unicycle` (``Q``, ``R``, ``C = I₃``, ``u_ref = (1, 0)``), wheelbase
    2; its suite control set is ``v ∈ [0, 5]``, ``φ ∈ [−0.6, 0.6]``. The steering is weighted
    30 times the speed in the LQR (``Ru = diag(1, 30)``): with ``Ru = I`` the feedback's
    steering spread right after the first measurement, ``c(δ)σ_φ`` ≈ 0.67, exceeds the 0.6
    bound, and no plan gets past its second interval.

    Parameters
    ----------
    wheelbase : float
        ``L > 0``.
    dt : float
        Measurement interval.
    process_noise, measurement_noise : array_like, optional
        ``Q`` and ``R`` (matrices or diagonals).
    Qx, Ru : array_like, optional
        LQR weights (matrices or diagonals); ``I`` and ``diag(1, 30)`` by default.

    Returns
    -------
    NonlinearSystem
    """
    L = as_positive("wheelbase", wheelbase)

    def f(x, u):
        return ca.vertcat(u[0] * ca.cos(x[2]), u[0] * ca.sin(x[2]), u[0] * ca.tan(u[1]) / L)

    return NonlinearSystem(f, 3, 2, np.eye(3), _diag("process_noise", process_noise,
                                                      [0.1, 0.1, 0.01], 3),
                           C=np.eye(3), R=_diag("measurement_noise", measurement_noise,
                                                [0.1, 0.1, 0.01], 3),
                           dt=dt, position=(0, 1), angles=(2,), u_ref=(1.0, 0.0),
                           Qx=_diag("Qx", Qx, None, 3), Ru=_diag("Ru", Ru, [1.0, 30.0], 2),
                           name="kinematic_car")


def fixed_wing(dt=0.5, process_noise=None, measurement_noise=None, Qx=None, Ru=None):
    """A fixed-wing aircraft at the kinematic level: state ``(x, y, z, ψ)``, control
    ``(v, ω, c)`` (airspeed, turn rate, climb rate), ``ẋ = v cos ψ``, ``ẏ = v sin ψ``,
    ``ż = c``, ``ψ̇ = ω``; it cannot stop (its suite control set has ``v ∈ [2, 6]``).

    Defaults: ``G = I₄``, ``Q = diag(0.1, 0.1, 0.05, 0.01)``, ``C = I₄``,
    ``R = diag(0.1, 0.1, 0.1, 0.01)``, ``u_ref = (3, 0, 0)``; the workspace is 3-D. The turn
    rate is weighted 10 in the LQR (``Ru = diag(1, 10, 1)``): with ``Ru = I`` the turn-rate
    spread after the first measurement exceeds its bound ``|ω| ≤ 1``.

    Parameters
    ----------
    dt : float
        Measurement interval.
    process_noise, measurement_noise : array_like, optional
        ``Q`` and ``R`` (matrices or diagonals).
    Qx, Ru : array_like, optional
        LQR weights (matrices or diagonals); ``I`` and ``diag(1, 10, 1)`` by default.

    Returns
    -------
    NonlinearSystem
    """
    def f(x, u):
        return ca.vertcat(u[0] * ca.cos(x[3]), u[0] * ca.sin(x[3]), u[2], u[1])

    return NonlinearSystem(f, 4, 3, np.eye(4), _diag("process_noise", process_noise,
                                                      [0.1, 0.1, 0.05, 0.01], 4),
                           C=np.eye(4), R=_diag("measurement_noise", measurement_noise,
                                                [0.1, 0.1, 0.1, 0.01], 4),
                           dt=dt, position=(0, 1, 2), angles=(3,), u_ref=(3.0, 0.0, 0.0),
                           Qx=_diag("Qx", Qx, None, 4), Ru=_diag("Ru", Ru, [1.0, 10.0, 1.0], 3),
                           name="fixed_wing")


#: The built-in robots by name.
ROBOTS = {"unicycle": unicycle, "kinematic_car": kinematic_car, "fixed_wing": fixed_wing}
