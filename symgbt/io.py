"""Problems as plain data and as TOML files.

:func:`problem_to_dict` and :func:`problem_from_dict` turn a :class:`~symgbt.Problem` into
lists, floats and strings and back (exactly: floats survive a JSON round trip);
:func:`load_toml` reads a problem file and names the key of anything wrong in it.
"""

from __future__ import annotations

import importlib
import inspect
import tomllib
from pathlib import Path

import numpy as np

from . import models
from ._docs import shared
from .belief import GaussianBelief
from .errors import ProblemFileError, SymgbtError
from .geometry import Box, Polytope
from .problem import Problem
from .robots import ROBOTS
from .sensing import Sensing, SensingRegion
from .settings import CheckSettings
from .systems import (
    LinearSystem,
    NonlinearSystem,
    double_integrator,
    single_integrator,
    system_from_dict,
)
from .tasks import TemporalTask, task_from_dict

__all__ = ["load_regions", "problem_to_dict", "problem_from_dict", "load_toml"]


@shared
def problem_to_dict(problem):
    """Plain-data form of a problem (lists, floats and strings) for saving.

    {problem}

    Returns
    -------
    dict
    """
    a = problem.arguments()
    a.update(substeps=problem.substeps, risk=problem.risk, barrier_rate=problem.barrier_rate,
             check=problem.check, gains=problem.gains)
    out = {
        "system": a["system"].to_dict(),
        "start": a["start"].to_dict(),
        "obstacles": [o.to_dict() for o in a["obstacles"]],
        "goal": None if a["goal"] is None else a["goal"].to_dict(),
        "bounds": a["bounds"].to_dict(),
        "control_bounds": a["control_bounds"].to_dict(),
        "velocity_bounds": (None if a["velocity_bounds"] is None
                            else a["velocity_bounds"].to_dict()),
        "p_safe": a["p_safe"],
        "gain": a["gain"].tolist(),
        "substeps": a["substeps"],
        "risk": a["risk"],
        "barrier_rate": a["barrier_rate"],
        "check": a["check"],
    }
    if a["sensing"] is not None:      # absent, not null, so older digests stay the same
        out["sensing"] = a["sensing"].to_dict()
    if a["gains"] is not None:
        out["gains"] = [g if isinstance(g, float) else g.tolist() for g in a["gains"]]
    if a["task"] is not None:         # the default task (reach the goal) is not written
        out["task"] = a["task"].to_dict()
    return out


@shared
def problem_from_dict(data):
    """Inverse of :func:`problem_to_dict`.

    {from_dict}

    Returns
    -------
    Problem
    """
    vb = data.get("velocity_bounds")
    system = system_from_dict(data["system"])
    substeps = data.get("substeps", 10)
    rate = data.get("barrier_rate")
    if rate is not None and rate == substeps / system.dt:
        rate = None                   # the default rate, which follows substeps
    settings = CheckSettings(substeps=substeps, risk=data.get("risk", "uniform"),
                             check=data.get("check", "barrier"), barrier_rate=rate,
                             gains=data.get("gains"))
    goal = None if data.get("goal") is None else Polytope.from_dict(data["goal"])
    task = data.get("task")
    return Problem(
        system,
        GaussianBelief.from_dict(data["start"]),
        [Polytope.from_dict(o) for o in data["obstacles"]],
        goal,
        Polytope.from_dict(data["bounds"]),
        Polytope.from_dict(data["control_bounds"]),
        data["p_safe"],
        gain=data.get("gain"),
        velocity_bounds=None if vb is None else Polytope.from_dict(vb),
        sensing=None if data.get("sensing") is None else Sensing.from_dict(data["sensing"]),
        settings=settings,
        task=None if task is None else task_from_dict(task, goal, system.position,
                                                      data["p_safe"]),
    )


# --------------------------------------------------------------------------- TOML
_TOP_KEYS = {"system", "start", "obstacles", "goal", "bounds", "control_bounds",
             "velocity_bounds", "p_safe", "settings", "planner", "sensing", "task",
             "regions"}
_SETTINGS = {"substeps", "risk", "check", "barrier_rate", "gain", "gains"}
_BUILT_IN = {"single_integrator": single_integrator, "double_integrator": double_integrator,
             **ROBOTS}


@shared
def load_toml(path):
    """Read a problem (and optional planner settings) from a TOML file.

    The file holds::

        p_safe = 0.1
        [system]            # either a built-in robot ...
        kind = "double_integrator"   # or "single_integrator", "unicycle", "kinematic_car",
        dt = 0.5                     # "fixed_wing"; their parameters (dt, process_noise,
                                     # measurement_noise, dim, wheelbase) are optional
        # ... or a Python entry point returning a system (its keyword arguments in args):
        # entry = "mypackage.robots:boat"
        # [system.args]
        # ... or the matrices: A, B, G, Q, C, R, dt, position
        [start]
        mean = [5.0, 5.0, 0.0, 0.0]
        Sigma = 0.1                  # a matrix, or a variance meaning variance * I
        [[obstacles]]                # boxes (lo, hi) or polytopes (H, g), any number
        lo = [17.0, 17.0]
        hi = [33.0, 33.0]
        [goal]                       # lo/hi or H/g
        [bounds]                     # lo/hi (the workspace)
        [control_bounds]             # lo/hi or H/g
        [velocity_bounds]            # optional, lo/hi
        [sensing]                    # optional: where the sensor measures
        outside = 25.0               # R outside every region (variance or matrix);
                                     # omit it for no measurement there
        [[sensing.regions]]          # lo/hi or H/g, and R (variance or matrix)
        lo = [0.0, 0.0]
        hi = [50.0, 30.0]
        R = 0.01
        task = "F[0,15] A & G[0,20] !B"   # optional: a temporal-logic task (symgbt.stl)
        [regions.A]                  # its regions: lo/hi or H/g
        lo = [5.0, 35.0]
        hi = [12.0, 45.0]
        [settings]                   # optional: substeps, risk, check, barrier_rate, gain,
                                     # gains (LQR weights or matrices, one chosen per edge)
        [planner]                    # optional: name, mode, time_limit, seed, parameters

    The problem is also checked against the belief model of the ``[planner]`` table's mode
    (``"ct"`` by default), so that a goal too small for its spread or control bounds its
    feedback cannot keep are reported with their key.

    {toml_file}

    Returns
    -------
    problem : Problem
    planner : dict
        The ``[planner]`` table (empty when absent).

    Raises
    ------
    ProblemFileError
        Naming the key that is missing or wrong (also as its ``parameter``).
    """
    path = Path(path)
    return _Reader(path).read(_read_toml(path))


def _read_toml(path):
    """The tables of a TOML file, or a :class:`ProblemFileError` saying why not."""
    try:
        return tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ProblemFileError(f"{path}: not valid TOML ({exc}).") from None
    except UnicodeDecodeError as exc:
        raise ProblemFileError(f"{path}: not a text file ({exc}).") from None


class _Reader:
    """Reads the tables of a problem file, naming the key of whatever fails."""

    def __init__(self, path):
        self.path = path

    def fail(self, key, msg):
        raise ProblemFileError(f"{self.path}: key {key!r}: {msg}", key)

    def need(self, table, key, where):
        if key not in table:
            self.fail(f"{where}.{key}" if where else key, "missing.")
        return table[key]

    def numeric(self, key, value, what="a number or an array of numbers"):
        """``value`` when it is a number or a (nested) array of numbers, else a clear error
        naming the key (TOML strings and booleans are not numbers)."""
        def ok(v):
            if isinstance(v, list):
                return all(ok(w) for w in v)
            return isinstance(v, int | float) and not isinstance(v, bool)
        if not ok(value):
            self.fail(key, f"must be {what}; got {value!r} ({_toml_type(value)}).")
        return value

    def number(self, key, value, integer=False):
        """``value`` when it is one number (an integer with ``integer``)."""
        kind = int if integer else int | float
        if isinstance(value, bool) or not isinstance(value, kind):
            self.fail(key, f"must be {'an integer' if integer else 'a number'}; got "
                           f"{value!r} ({_toml_type(value)}).")
        return value

    def build(self, key, fn, *args, **kw):
        try:
            return fn(*args, **kw)
        except SymgbtError as exc:
            err = str(exc)
        self.fail(key, err)

    def table(self, key, value, what):
        if not isinstance(value, dict):
            self.fail(key, f"must be a table with {what}; got {type(value).__name__}.")
        return value

    def polytope(self, key, table, box_only=False):
        self.table(key, table, "lo/hi" if box_only else "lo/hi or H/g")
        extra = set(table) - {"lo", "hi", "H", "g"}
        if extra:
            self.fail(f"{key}.{sorted(extra)[0]}", "unknown key; expected lo/hi or H/g.")
        box, poly = {"lo", "hi"} & set(table), {"H", "g"} & set(table)
        if box and poly:
            self.fail(key, "must give either lo/hi (a box) or H/g (a polytope), not both.")
        for k in set(table) & {"lo", "hi", "H", "g"}:
            self.numeric(f"{key}.{k}", table[k])
        if box:
            return self.build(key, Box, self.need(table, "lo", key), self.need(table, "hi", key))
        if box_only:
            self.fail(key, "must give lo and hi.")
        if poly:
            return self.build(key, Polytope, self.need(table, "H", key),
                              self.need(table, "g", key))
        self.fail(key, "must give lo and hi (a box) or H and g (a polytope).")

    def system(self, sysd):
        self.table("system", sysd, "kind, entry, or the matrices A, B, G, Q, C, R, dt")
        kind = sysd.get("kind")
        if "entry" in sysd:
            return self.entry_point(sysd)
        if kind is not None:
            if kind not in _BUILT_IN:
                self.fail("system.kind", f"must be one of {sorted(_BUILT_IN)}; got {kind!r}.")
            allowed = set(inspect.signature(_BUILT_IN[kind]).parameters)
            extra = set(sysd) - {"kind"} - allowed
            if extra:
                self.fail(f"system.{sorted(extra)[0]}", f"unknown key for the built-in system "
                          f"{kind!r}; expected {', '.join(sorted(allowed))}.")
            args = {k: self.numeric(f"system.{k}", v) for k, v in sysd.items() if k != "kind"}
            return self.build("system", _BUILT_IN[kind], **args)
        extra = set(sysd) - {"A", "B", "G", "Q", "C", "R", "dt", "position"}
        if extra:
            self.fail(f"system.{sorted(extra)[0]}",
                      "unknown key; expected kind, or A, B, G, Q, C, R, dt, position.")
        mats = {k: self.numeric(f"system.{k}", self.need(sysd, k, "system"))
                for k in ("A", "B", "G", "Q", "C", "R", "dt")}
        return self.build("system", LinearSystem, **mats, position=sysd.get("position", (0, 1)))

    def entry_point(self, sysd):
        """A system from ``entry = "module:function"`` called with ``[system.args]``."""
        extra = set(sysd) - {"entry", "args"}
        if extra:
            self.fail(f"system.{sorted(extra)[0]}", "unknown key with entry; expected args.")
        entry = sysd["entry"]
        if not isinstance(entry, str) or entry.count(":") != 1 or not all(entry.split(":")):
            self.fail("system.entry", f"must be 'module:function'; got {entry!r}.")
        module, func = entry.split(":")
        try:
            fn = getattr(importlib.import_module(module), func)
        except (ImportError, AttributeError) as exc:
            self.fail("system.entry", f"must name an importable function; {entry!r} gave "
                      f"{type(exc).__name__}: {exc}.")
        args = sysd.get("args", {})
        self.table("system.args", args, "keyword arguments of the entry point")
        try:
            system = fn(**args)
        except SymgbtError as exc:
            self.fail(f"system.{exc.parameter}" if exc.parameter else "system.entry", str(exc))
        except Exception as exc:  # noqa: BLE001 - the user's code
            self.fail("system.entry", f"{entry} raised {type(exc).__name__}: {exc}")
        if not isinstance(system, LinearSystem | NonlinearSystem):
            self.fail("system.entry", f"must return a LinearSystem or NonlinearSystem; {entry} "
                      f"returned {type(system).__name__}.")
        return system

    def start(self, st, n):
        self.table("start", st, "mean and Sigma")
        extra = set(st) - {"mean", "Sigma", "Lambda"}
        if extra:
            self.fail(f"start.{sorted(extra)[0]}", "unknown key; expected mean, Sigma, Lambda.")
        mean = self.numeric("start.mean", self.need(st, "mean", "start"), "a list of numbers")
        if np.ndim(mean) != 1 or len(mean) != n:
            self.fail("start.mean", f"must be a list of {n} numbers (the system's states); got "
                                    f"{mean!r}.")
        Sig = self.numeric("start.Sigma", self.need(st, "Sigma", "start"),
                           "a variance or a matrix of numbers")
        if np.isscalar(Sig):
            Sig = float(Sig) * np.eye(n)
        Lam = st.get("Lambda")
        if Lam is not None:
            self.numeric("start.Lambda", Lam, "a variance or a matrix of numbers")
        if Lam is not None and np.isscalar(Lam):
            Lam = float(Lam) * np.eye(n)
        return self.build("start", GaussianBelief, mean, Sig, Lam)

    def noise(self, key, value, p):
        self.numeric(key, value, "a variance or a matrix of numbers")
        if np.isscalar(value):
            value = float(value) * np.eye(p)
        return value

    def sensing(self, table, system):
        self.table("sensing", table, "regions and outside")
        extra = set(table) - {"regions", "outside"}
        if extra:
            self.fail(f"sensing.{sorted(extra)[0]}", "unknown key; expected regions, outside.")
        regions = table.get("regions", [])
        if not isinstance(regions, list):
            self.fail("sensing.regions", "must be an array of tables ([[sensing.regions]]).")
        p = system.n_outputs
        out = []
        for i, r in enumerate(regions):
            key = f"sensing.regions[{i}]"
            self.table(key, r, "lo/hi or H/g and R")
            R = self.noise(f"{key}.R", self.need(r, "R", key), p)
            poly = self.polytope(key, {k: v for k, v in r.items() if k != "R"})
            out.append(self.build(f"{key}.R", SensingRegion, poly, R))  # R checked below
        outside = table.get("outside")
        if outside is not None:
            outside = self.noise("sensing.outside", outside, p)
        try:
            sensing = Sensing(out, outside)
            sensing.validate(system)
        except SymgbtError as exc:
            key = exc.parameter or "sensing"
            self.fail(key if key.startswith("sensing") else f"sensing.{key}", str(exc))
        return sensing

    def task(self, data):
        """The temporal-logic task of ``task`` over the ``[regions]`` table, or None."""
        text, regions = data.get("task"), data.get("regions")
        if text is None:
            if regions is not None:
                self.fail("regions", "given without a task; add task = \"...\" (a formula "
                                     "over them).")
            return None
        if not isinstance(text, str):
            self.fail("task", f"must be a formula as a string; got {text!r} "
                              f"({_toml_type(text)}).")
        self.table("regions", self.need(data, "regions", ""), "one table per region")
        polys = {name: self.polytope(f"regions.{name}", r) for name, r in regions.items()}
        try:
            return TemporalTask(text, polys)
        except SymgbtError as exc:
            key = exc.parameter or "task"
            self.fail(key if key.startswith(("task", "regions")) else f"task.{key}", str(exc))

    def key_of(self, parameter):
        """The file key of a :class:`Problem` argument."""
        if parameter is not None and parameter.split("[")[0] in _SETTINGS:
            return f"settings.{parameter}"
        return parameter if parameter is not None else "settings"

    def read(self, data):
        unknown = set(data) - _TOP_KEYS
        if unknown:
            self.fail(sorted(unknown)[0], f"unknown key; expected some of {sorted(_TOP_KEYS)}.")
        system = self.system(self.need(data, "system", ""))
        start = self.start(self.need(data, "start", ""), system.n_states)
        obs = data.get("obstacles", [])
        if not isinstance(obs, list):
            self.fail("obstacles", "must be an array of tables ([[obstacles]]).")
        obstacles = [self.polytope(f"obstacles[{i}]", o) for i, o in enumerate(obs)]
        # a temporal task may do without a goal
        goal = (None if "goal" not in data and "task" in data
                else self.polytope("goal", self.need(data, "goal", "")))
        bounds = self.polytope("bounds", self.need(data, "bounds", ""), box_only=True)
        ubox = self.polytope("control_bounds", self.need(data, "control_bounds", ""))
        vb = data.get("velocity_bounds")
        vel = None if vb is None else self.polytope("velocity_bounds", vb, box_only=True)
        settings = self.table("settings", data.get("settings", {}), "some of "
                              f"{sorted(_SETTINGS)}")
        extra = set(settings) - _SETTINGS
        if extra:
            self.fail(f"settings.{sorted(extra)[0]}",
                      f"unknown key; expected some of {sorted(_SETTINGS)}.")
        p_safe = self.number("p_safe", self.need(data, "p_safe", ""))
        for k in ("substeps",):
            if k in settings:
                self.number(f"settings.{k}", settings[k], integer=True)
        for k in ("barrier_rate",):
            if k in settings:
                self.number(f"settings.{k}", settings[k])
        if "gain" in settings:
            self.numeric("settings.gain", settings["gain"], "a matrix of numbers")
        for k in ("risk", "check"):
            if k in settings and not isinstance(settings[k], str):
                self.fail(f"settings.{k}", f"must be a string; got {settings[k]!r} "
                                           f"({_toml_type(settings[k])}).")
        sensing = (None if data.get("sensing") is None
                   else self.sensing(data["sensing"], system))
        task = self.task(data)
        planner = self.table("planner", data.get("planner", {}), "name, mode, time_limit, "
                             "seed and planner parameters")
        for k in ("name", "mode"):
            if k in planner and not isinstance(planner[k], str):
                self.fail(f"planner.{k}", f"must be a string; got {planner[k]!r} "
                                          f"({_toml_type(planner[k])}).")
        if "seed" in planner:
            self.number("planner.seed", planner["seed"], integer=True)
        if "time_limit" in planner:
            self.number("planner.time_limit", planner["time_limit"])
            if not planner["time_limit"] > 0:
                self.fail("planner.time_limit", f"must be a number of seconds > 0; got "
                                                f"{planner['time_limit']!r}.")
        try:
            gain = settings.pop("gain", None)
            check = CheckSettings(**settings)
            problem = Problem(system, start, obstacles, goal, bounds, ubox, p_safe,
                              gain=gain, velocity_bounds=vel, sensing=sensing, settings=check,
                              task=task)
            mode = planner.get("mode", "ct")
            try:
                model = models.model(problem, mode)
            except SymgbtError as exc:
                self.fail("planner.mode", str(exc))
            model.check_feasible()
        except ProblemFileError:
            raise
        except SymgbtError as exc:
            self.fail(self.key_of(exc.parameter), str(exc))
        return problem, dict(planner)


@shared
def load_regions(path):
    """Read the regions of a temporal-logic task from a TOML file: one table per region,
    ``lo``/``hi`` (a box) or ``H``/``g`` (a polytope), named as the formula names them.

    {toml_file}

    Returns
    -------
    dict of str to Polytope

    Raises
    ------
    ProblemFileError
        Naming the key that is wrong.
    """
    path = Path(path)
    data = _read_toml(path)
    reader = _Reader(path)
    if not data:
        reader.fail("regions", "the file holds no region (one table each: [A] lo, hi).")
    return {name: reader.polytope(name, r) for name, r in data.items()}


def _toml_type(value):
    """The TOML name of a value's type, for messages."""
    if isinstance(value, bool):
        return "a boolean"
    if isinstance(value, str):
        return "a string"
    if isinstance(value, list):
        return "an array"
    if isinstance(value, dict):
        return "a table"
    return type(value).__name__
