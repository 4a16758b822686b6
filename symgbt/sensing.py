"""Where the robot can measure: sensing regions and the schedule they give a plan.

A :class:`Sensing` declares, for the workspace, which measurement covariance ``R`` the
sensor ``z = Cx + v`` has where: a list of :class:`SensingRegion` (a convex polytope in
workspace coordinates and its ``R``), and ``outside``, the ``R`` used where no region
applies, or ``None`` for no measurement there. The sensor matrix ``C`` is the system's.

The schedule of a plan is decided by its nominal: at each measurement time ``t_k`` the
sensor is that of the first region containing the nominal position ``x̌(t_k)``, else
``outside``. Without a measurement the belief does not jump (``Σ`` and ``Λ`` flow on, and
``Γ = Σ + Λ`` is continuous as it is across a jump). Because the schedule depends on the
nominal only, it is known before any covariance is propagated.
"""

from __future__ import annotations

import numpy as np

from ._validation import as_covariance, as_list
from .errors import ArgumentTypeError, DimensionError
from .geometry import Polytope

__all__ = ["Sensing", "SensingRegion", "Schedule"]


class SensingRegion:
    """A region of the workspace where the sensor has measurement covariance ``R``.

    Parameters
    ----------
    region : Polytope
        Where, in workspace coordinates.
    R : array_like, shape (p, p)
        The measurement covariance there: symmetric positive definite (checked by
        :class:`Sensing`, which names the region's index), of the system's measurement size
        (checked by :class:`~symgbt.Problem`).
    """

    __slots__ = ("region", "R")

    def __init__(self, region, R):
        if not isinstance(region, Polytope):
            raise ArgumentTypeError(f"region must be a Polytope; got {type(region).__name__}.",
                                    "region")
        self.region = region
        try:
            self.R = np.array(R, dtype=float)
        except (TypeError, ValueError):
            raise ArgumentTypeError(f"R must be a numeric matrix; got {type(R).__name__}.",
                                    "R") from None

    def to_dict(self):
        """Plain-data form for saving."""
        return {"region": self.region.to_dict(), "R": self.R.tolist()}

    @classmethod
    def from_dict(cls, data):
        """Inverse of :meth:`to_dict`."""
        return cls(Polytope.from_dict(data["region"]), data["R"])

    def __repr__(self):
        return f"SensingRegion({self.region!r}, R diag={np.diag(self.R).tolist()})"


class Sensing:
    """Sensing regions and what the sensor does outside them (see the module docstring).

    Parameters
    ----------
    regions : sequence of SensingRegion
        In order of priority: at a measurement time the first containing the nominal
        position decides.
    outside : array_like, shape (p, p), optional
        ``R`` where no region contains the position; ``None`` (default): no measurement.

    Attributes
    ----------
    regions : list of SensingRegion
    outside : ndarray or None
    """

    def __init__(self, regions, outside=None):
        self.regions = as_list("regions", regions, "SensingRegion")
        for i, r in enumerate(self.regions):
            if not isinstance(r, SensingRegion):
                raise ArgumentTypeError(f"regions[{i}] must be a SensingRegion; got "
                                        f"{type(r).__name__}.", f"regions[{i}]")
            r.R = as_covariance(f"regions[{i}].R", r.R, definite=True)
        self.outside = None if outside is None else as_covariance("outside", outside,
                                                                  definite=True)
        for i, r in enumerate(self.regions[1:], 1):
            d0 = self.regions[0].region.dim
            if r.region.dim != d0:
                raise DimensionError(f"regions[{i}] must be a {d0}-D region like regions[0]; "
                                     f"got a {r.region.dim}-D polytope.", f"regions[{i}]")
        faces = [r.region.unit_faces for r in self.regions]
        self._H = [H for H, _ in faces]
        self._g = [g for _, g in faces]
        # every face at once, for the one-position query of a search's every interval
        d = self.regions[0].region.dim if self.regions else 0
        self._H_all = np.vstack(self._H) if faces else np.zeros((0, d))
        self._g_all = np.concatenate(self._g) if faces else np.zeros(0)
        ends = np.cumsum([0] + [len(g) for g in self._g])
        self._slices = list(zip(ends[:-1].tolist(), ends[1:].tolist()))

    def validate(self, system, name="sensing"):
        """Check the regions and covariances against a system.

        Parameters
        ----------
        system : LinearSystem
            The system (its workspace dimension and measurement size).
        name : str
            How the sensing is called in messages.

        Raises
        ------
        DimensionError
            Naming the region (``sensing.regions[i]``) of the wrong dimension or whose ``R``
            has the wrong shape.
        """
        d, p = len(system.position), system.n_outputs
        for i, r in enumerate(self.regions):
            if r.region.dim != d:
                raise DimensionError(f"{name}.regions[{i}] must be a {d}-D region (the "
                                     f"workspace's dimension); got a {r.region.dim}-D "
                                     f"polytope.", f"{name}.regions[{i}]")
            if r.R.shape != (p, p):
                raise DimensionError(f"{name}.regions[{i}].R must have shape ({p}, {p}) (the "
                                     f"system's measurement size); got {r.R.shape}.",
                                     f"{name}.regions[{i}]")
        if self.outside is not None and self.outside.shape != (p, p):
            raise DimensionError(f"{name}.outside must have shape ({p}, {p}) (the system's "
                                 f"measurement size); got {self.outside.shape}.",
                                 f"{name}.outside")

    def sensor(self, position):
        """Which sensor applies at ``position``: a region's index, ``-1`` for ``outside``.

        Parameters
        ----------
        position : ndarray, shape (d,) or (N, d)
            Workspace position(s).

        Returns
        -------
        int or ndarray of int
        """
        if np.ndim(position) == 1:
            if not self._slices:
                return -1
            ok = (self._H_all @ position <= self._g_all).tolist()   # (lists: faster here)
            for i, (a, b) in enumerate(self._slices):
                if all(ok[a:b]):
                    return i
            return -1
        P = np.atleast_2d(position)
        out = np.full(P.shape[0], -1, dtype=np.int64)
        if not self._slices:
            return out
        ok = P @ self._H_all.T <= self._g_all           # every face at once
        for i in range(len(self._slices) - 1, -1, -1):  # the first region holding it wins
            a, b = self._slices[i]
            out[np.logical_and.reduce(ok[:, a:b], axis=1)] = i
        return out

    def faces(self):
        """Every region's faces at once, as :meth:`sensor` tests them: ``(H, g, starts)``
        with region ``i`` the rows ``starts[i] .. starts[i + 1] − 1`` of ``H p <= g`` (unit
        normals), the first region holding a position its sensor.

        Returns
        -------
        H : ndarray, shape (faces, d)
        g : ndarray, shape (faces,)
        starts : ndarray of int, shape (regions + 1,)
        """
        starts = [a for a, _ in self._slices] + [len(self._g_all)]
        return self._H_all, self._g_all, np.array(starts, dtype=np.int64)

    def noise(self, index):
        """The ``R`` of a sensor, or None for no measurement.

        Parameters
        ----------
        index : int
            A region's index, ``-1`` for ``outside`` (as :meth:`sensor` returns).

        Returns
        -------
        ndarray or None
        """
        return self.outside if index < 0 else self.regions[index].R

    def schedule(self, positions):
        """The schedule of nominal positions at ``t_1 .. t_k``.

        Parameters
        ----------
        positions : ndarray, shape (k, d)

        Returns
        -------
        Schedule
        """
        return Schedule([self.noise(int(i)) for i in np.atleast_1d(self.sensor(positions))])

    def to_dict(self):
        """Plain-data form for saving."""
        return {"regions": [r.to_dict() for r in self.regions],
                "outside": None if self.outside is None else self.outside.tolist()}

    @classmethod
    def from_dict(cls, data):
        """Inverse of :meth:`to_dict`."""
        return cls([SensingRegion.from_dict(r) for r in data["regions"]], data.get("outside"))

    def __repr__(self):
        out = "none" if self.outside is None else f"diag={np.diag(self.outside).tolist()}"
        return f"Sensing({len(self.regions)} regions, outside {out})"


class Schedule:
    """The measurements of a plan at ``t_1 .. t_k``: the ``R`` of each, or None for none.

    Parameters
    ----------
    noises : sequence of ndarray or None
        One per measurement time.
    """

    def __init__(self, noises):
        self.noises = list(noises)

    @classmethod
    def everywhere(cls, R, k):
        """The schedule of a sensor with covariance ``R`` at every one of ``k`` times."""
        return cls([R] * k)

    @property
    def measured(self):
        """Whether each time has a measurement, bool array of shape (k,)."""
        return np.array([R is not None for R in self.noises], dtype=bool)

    def matrices(self, p):
        """The ``R`` of each time as an array, zeros where nothing is measured.

        Parameters
        ----------
        p : int
            The measurement size.

        Returns
        -------
        ndarray, shape (k, p, p)
        """
        return np.array([np.zeros((p, p)) if R is None else R for R in self.noises]).reshape(
            -1, p, p)

    def __len__(self):
        return len(self.noises)

    def __getitem__(self, k):
        return self.noises[k]
