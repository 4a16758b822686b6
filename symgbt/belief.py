"""Gaussian beliefs, belief trajectories and the Wasserstein-2 distance between them.

A belief ``b = (x̄, Σ, Λ)`` holds the nominal mean ``x̄``, the estimation-error covariance
``Σ`` and the covariance ``Λ`` of the state estimate around the nominal. The state itself
is distributed as ``N(x̄, Γ)`` with the total covariance ``Γ = Σ + Λ``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._linalg import sqrt_psd, symmetrize
from ._validation import as_array, as_covariance, as_vector
from .errors import DimensionError, NonFiniteError

__all__ = ["GaussianBelief", "BeliefTrajectory", "IntervalGrid", "wasserstein2", "bures2"]


class GaussianBelief:
    """A Gaussian belief ``(mean, Sigma, Lambda)``.

    Parameters
    ----------
    mean : array_like, shape (n,)
        Nominal mean ``x̄``.
    Sigma : array_like, shape (n, n)
        Estimation-error covariance (symmetric positive semi-definite).
    Lambda : array_like, shape (n, n), optional
        Covariance of the estimate around the nominal; zero by default.
    """

    __slots__ = ("mean", "Sigma", "Lambda")

    def __init__(self, mean, Sigma, Lambda=None):
        self.mean = as_vector("mean", mean)
        n = self.mean.shape[0]
        self.Sigma = as_covariance("Sigma", Sigma, n=n)
        self.Lambda = np.zeros((n, n)) if Lambda is None else as_covariance("Lambda", Lambda, n=n)

    @classmethod
    def computed(cls, mean, Sigma, Lambda):
        """A belief the library computed itself (the dynamics' Kalman update): shapes and
        the PSD test are its own, so only finiteness is checked; the covariances are
        symmetrised as the constructor does.

        Parameters
        ----------
        mean : ndarray, shape (n,)
        Sigma, Lambda : ndarray, shape (n, n)

        Returns
        -------
        GaussianBelief

        Raises
        ------
        NonFiniteError
            When an entry is NaN or infinite.
        """
        mean = np.array(mean, dtype=float)
        Sigma, Lambda = np.asarray(Sigma, dtype=float), np.asarray(Lambda, dtype=float)
        if not (np.isfinite(mean).all() and np.isfinite(Sigma).all()
                and np.isfinite(Lambda).all()):
            raise NonFiniteError("the propagated belief must be finite; got NaN or inf (the "
                                 "dynamics diverged).", "belief")
        b = object.__new__(cls)
        b.mean, b.Sigma, b.Lambda = mean, 0.5 * (Sigma + Sigma.T), 0.5 * (Lambda + Lambda.T)
        return b

    @property
    def n(self):
        """State dimension."""
        return self.mean.shape[0]

    @property
    def total_cov(self):
        """The total covariance ``Γ = Σ + Λ``."""
        return self.Sigma + self.Lambda

    def wasserstein2(self, other):
        """Wasserstein-2 distance between the state distributions ``N(x̄, Γ)``.

        Parameters
        ----------
        other : GaussianBelief
            The other belief.

        Returns
        -------
        float
        """
        return wasserstein2(self.mean, self.total_cov, other.mean, other.total_cov)

    def copy(self):
        """A deep copy."""
        return GaussianBelief(self.mean.copy(), self.Sigma.copy(), self.Lambda.copy())

    def to_dict(self):
        """Plain-data form for saving."""
        return {
            "mean": self.mean.tolist(),
            "Sigma": self.Sigma.tolist(),
            "Lambda": self.Lambda.tolist(),
        }

    @classmethod
    def from_dict(cls, data):
        """Inverse of :meth:`to_dict`."""
        return cls(data["mean"], data["Sigma"], data.get("Lambda"))

    def __repr__(self):
        return f"GaussianBelief(mean={np.array2string(self.mean, precision=4)}, n={self.n})"

    def __getstate__(self):
        return (self.mean, self.Sigma, self.Lambda)

    def __setstate__(self, state):
        self.mean, self.Sigma, self.Lambda = state


def wasserstein2(mean1, cov1, mean2, cov2):
    """Exact Wasserstein-2 distance between ``N(mean1, cov1)`` and ``N(mean2, cov2)``.

    ``W2² = |m1 − m2|² + B²(C1, C2)`` with the squared Bures distance of :func:`bures2`.

    Parameters
    ----------
    mean1, mean2 : array_like, shape (n,)
        Means.
    cov1, cov2 : array_like, shape (n, n)
        Covariances (symmetric positive semi-definite).

    Returns
    -------
    float
    """
    m1 = as_vector("mean1", mean1)
    n = m1.shape[0]
    m2 = as_vector("mean2", mean2, size=n)
    c1 = as_covariance("cov1", cov1, n=n)
    c2 = as_covariance("cov2", cov2, n=n)
    return float(np.sqrt(float(np.sum((m1 - m2) ** 2)) + float(bures2(c1, c2))))


def bures2(cov1, cov2, root2=None):
    """Squared Bures distance ``tr(C1 + C2 − 2 (C2^{1/2} C1 C2^{1/2})^{1/2})``, never negative.

    The covariance part of the squared Wasserstein-2 distance between Gaussians. It is
    batched over the leading axes of either argument (NumPy broadcasting), and clipped at 0:
    for equal or nearly equal covariances rounding makes the trace expression slightly
    negative, and its square root would be NaN. This is the one implementation the
    planners' nearest-neighbour queries and SST's witnesses use.

    Parameters
    ----------
    cov1 : array_like, shape (..., n, n)
        Covariance(s) ``C1``.
    cov2 : array_like, shape (..., n, n)
        Covariance(s) ``C2``.
    root2 : array_like, shape (..., n, n), optional
        ``C2^{1/2}`` when already known (a fixed ``C2`` queried many times); unused for
        ``n = 2``, whose trace of the root has a closed form.

    Returns
    -------
    float or ndarray
    """
    c1, c2 = np.asarray(cov1, dtype=float), np.asarray(cov2, dtype=float)
    tr = np.trace(c1, axis1=-2, axis2=-1) + np.trace(c2, axis1=-2, axis2=-1)
    if c1.shape[-1] == 2:
        # X = C2^{1/2} C1 C2^{1/2} is 2 × 2: tr X^{1/2} = sqrt(tr X + 2 sqrt(det X)), with
        # tr X = tr(C1 C2) and det X = det C1 det C2 (no square root of a matrix)
        det = lambda c: c[..., 0, 0] * c[..., 1, 1] - c[..., 0, 1] * c[..., 1, 0]  # noqa: E731
        trX = np.einsum("...ij,...ji->...", c1, c2)
        root = np.sqrt(np.maximum(trX + 2.0 * np.sqrt(np.maximum(det(c1) * det(c2), 0.0)),
                                  0.0))
        return np.maximum(tr - 2.0 * root, 0.0)
    r2 = sqrt_psd(c2) if root2 is None else root2
    ev = np.linalg.eigvalsh(symmetrize(r2 @ c1 @ r2))
    return np.maximum(tr - 2.0 * np.sqrt(np.clip(ev, 0.0, None)).sum(axis=-1), 0.0)


class BeliefTrajectory:
    """Beliefs along a plan, on a time grid.

    At a measurement time the stored belief is the one after the Kalman update. For the
    continuous-time model the grid is dense (``k * m + 1`` points for ``k`` intervals of
    ``m`` sub-steps); for the discrete-time model it holds the measurement times only.

    Parameters
    ----------
    times : array_like, shape (N,)
        Increasing times.
    means : array_like, shape (N, n)
        Nominal means.
    Sigma, Lambda : array_like, shape (N, n, n)
        Estimation-error and estimate covariances.
    controls : array_like, shape (k, m), optional
        The nominal control of each measurement interval.
    dynamics : BeliefDynamics or DiscreteBeliefDynamics, or a list of them, optional
        The model that produced the trajectory (one per interval when the gain changes
        between intervals); needed by :meth:`sample`.
    t0 : float, optional
        Start time (default ``times[0]``).
    """

    def __init__(self, times, means, Sigma, Lambda, controls=None, dynamics=None, t0=None):
        self.times = as_array("times", times, ndim=1)
        N = self.times.shape[0]
        self.means = as_array("means", means, shape=(N, None))
        n = self.means.shape[1]
        self.Sigma = as_array("Sigma", Sigma, shape=(N, n, n))
        self.Lambda = as_array("Lambda", Lambda, shape=(N, n, n))
        if N == 0 or np.any(np.diff(self.times) <= 0):
            raise DimensionError("times must be a non-empty strictly increasing array.")
        self.controls = None if controls is None else as_array("controls", controls, ndim=2)
        self.dynamics = dynamics
        self.t0 = float(self.times[0] if t0 is None else t0)

    def __len__(self):
        return self.times.shape[0]

    @property
    def stride(self):
        """Grid points per measurement interval: ``m`` on a dense grid, 1 at measurement times.

        ``belief[::stride]`` are the beliefs at the measurement times.
        """
        k = 0 if self.controls is None else self.controls.shape[0]
        return max(1, (len(self) - 1) // k) if k else 1

    @property
    def total_cov(self):
        """Total covariance ``Γ = Σ + Λ`` at every grid point, shape (N, n, n)."""
        return self.Sigma + self.Lambda

    @property
    def final(self):
        """The last belief (after the update at the final measurement time)."""
        return self[-1]

    def __getitem__(self, i):
        return GaussianBelief(self.means[i], self.Sigma[i], self.Lambda[i])

    def sample(self, t):
        """The exact belief at time ``t``, re-propagated from the last grid point before it.

        Parameters
        ----------
        t : float
            A time in ``[times[0], times[-1]]``. At a measurement time the belief after the
            update is returned.

        Returns
        -------
        GaussianBelief
        """
        t = float(t)
        lo, hi = self.times[0], self.times[-1]
        tol = 1e-12 * max(1.0, abs(hi))
        if not (lo - tol <= t <= hi + tol):
            raise ValueError(f"t must lie in [{lo}, {hi}]; got {t}.")
        i = int(np.searchsorted(self.times, t + tol, side="right")) - 1
        i = min(max(i, 0), len(self) - 1)
        tau = t - self.times[i]
        if tau <= tol:
            return self[i]
        if self.dynamics is None or self.controls is None:
            raise ValueError("sample() needs the trajectory's dynamics and controls.")
        dyn = self.dynamics
        dt = (dyn[0] if isinstance(dyn, list) else dyn).system.dt
        k = int(np.floor((self.times[i] - self.t0) / dt + 1e-9))
        k = min(k, self.controls.shape[0] - 1)
        return (dyn[k] if isinstance(dyn, list) else dyn).flow(self[i], self.controls[k], tau)

    def __repr__(self):
        return f"BeliefTrajectory(N={len(self)}, t=[{self.times[0]:g}, {self.times[-1]:g}])"


@dataclass(frozen=True)
class IntervalGrid:
    """The expected belief of one interval at the points its model checks (before the
    update at its end): what a task's own chance constraints are evaluated on.

    Attributes
    ----------
    times : ndarray, shape (P,)
        From the interval's start.
    means : ndarray, shape (P, n)
        Nominal means.
    rates : ndarray or None, shape (P, n)
        Their time derivatives (None for a check at the points only).
    Gamma : ndarray, shape (P, n, n)
        ``Σ + Λ``.
    Gamma_rate : ndarray or None, shape (P, n, n)
        Its time derivative.
    barrier_rate : float or None
        ``λ`` of the barrier condition ``ḣ + λh ≥ 0`` between points (None: points only).
    """

    times: np.ndarray
    means: np.ndarray
    rates: np.ndarray | None
    Gamma: np.ndarray
    Gamma_rate: np.ndarray | None
    barrier_rate: float | None
