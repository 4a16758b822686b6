"""Every public callable is documented in numpydoc style, parameter by parameter."""

import enum
import importlib
import inspect
import pkgutil
import re

import symgbt as sg


def public_modules():
    """Every module of the package whose name has no leading underscore, walked by pkgutil."""
    out = [sg]
    for info in pkgutil.walk_packages(sg.__path__, prefix="symgbt."):
        if not any(part.startswith("_") for part in info.name.split(".")[1:]):
            out.append(importlib.import_module(info.name))
    return out


MODULES = public_modules()


def test_the_walk_finds_the_modules():
    names = {m.__name__ for m in MODULES}
    for name in ("symgbt.dynamics", "symgbt.systems", "symgbt.belief", "symgbt.models",
                 "symgbt.models.lti", "symgbt.constraints", "symgbt.io", "symgbt.experiments",
                 "symgbt.planners.termination", "symgbt.cli"):
        assert name in names
    for m in MODULES:
        assert hasattr(m, "__all__") or m.__name__ == "symgbt.cli", m.__name__


def public_callables():
    seen = set()
    for mod in MODULES:
        for name in getattr(mod, "__all__", []):
            obj = getattr(mod, name)
            if inspect.ismodule(obj) or not callable(obj) or id(obj) in seen:
                continue
            seen.add(id(obj))
            yield f"{mod.__name__}.{name}", obj
            if inspect.isclass(obj):
                for attr, member in vars(obj).items():
                    if attr.startswith("_") or not inspect.isfunction(member):
                        continue
                    yield f"{mod.__name__}.{name}.{attr}", member


def documented_params(doc):
    m = re.search(r"Parameters\n\s*-{5,}\n(.*?)(\n\s*\n\s*[A-Z][a-z]+\n\s*-{5,}|\Z)", doc, re.S)
    if not m:
        return set()
    names = set()
    for line in m.group(1).splitlines():
        hit = re.match(r"\s*([A-Za-z_][\w, ]*?)\s*:", line)
        if hit and not line.startswith(" " * 8):
            names.update(n.strip() for n in hit.group(1).split(","))
    return names


def test_every_public_parameter_is_documented():
    missing = []
    for qual, obj in public_callables():
        doc = inspect.getdoc(obj) or ""
        if not doc:
            missing.append(f"{qual}: no docstring")
            continue
        if inspect.isclass(obj) and issubclass(obj, BaseException | enum.Enum):
            continue
        try:
            params = [p for p in inspect.signature(obj).parameters.values()
                      if p.name not in ("self", "cls") and p.kind not in (p.VAR_POSITIONAL,
                                                                           p.VAR_KEYWORD)]
        except (TypeError, ValueError):
            continue
        if inspect.isclass(obj) and hasattr(obj, "__dataclass_fields__") and "Attributes" in doc:
            continue
        have = documented_params(doc)
        for p in params:
            if p.name not in have:
                missing.append(f"{qual}: parameter {p.name!r} undocumented")
    assert not missing, "\n".join(missing)


def test_no_keyword_argument_is_silently_ignored():
    """Public callables that take **kwargs are few, and each rejects an unknown keyword."""
    import pytest

    takes = set()
    for qual, obj in public_callables():
        target = obj.__init__ if inspect.isclass(obj) else obj
        if not getattr(target, "__module__", "").startswith("symgbt"):
            continue  # an __init__ inherited from object, Exception or Enum
        params = inspect.signature(obj).parameters.values()
        if any(p.kind is p.VAR_KEYWORD for p in params):
            takes.add(qual)
    assert takes == {
        "symgbt.Problem.replace", "symgbt.plan", "symgbt.planners.Planner.set_params",
        "symgbt.planners.planner", "symgbt.montecarlo.MonteCarloReport",
        "symgbt.CheckSettings.replace", "symgbt.Replanning", "symgbt.Run",
        # OMPL's planner parameters by name, checked against its bound setters at solve
        "symgbt.planners.ompl.OMPLPlanner.set_params", "symgbt.planners.ompl.setup",
    }
    with pytest.raises(TypeError, match="bogus"):
        sg.Replanning(bogus=1)
    with pytest.raises(TypeError, match="unknown fields"):
        sg.Run(bogus=1)
    problem = sg.benchmarks.problem("env1")
    with pytest.raises(TypeError, match="unknown"):
        sg.RRT().set_params(bogus=1)
    with pytest.raises(TypeError, match="bogus"):
        sg.planners.TreePlanner(bogus=1)
    with pytest.raises(TypeError, match="bogus"):
        sg.SST(bogus=1)
    # the planners' full signatures, derived from the __init__ chain
    assert list(inspect.signature(sg.SST).parameters)[:3] == ["goal_bias", "max_steps",
                                                               "n_candidates"]
    assert set(sg.SST().get_params()) == set(inspect.signature(sg.SST).parameters)
    assert sg.SST().get_params()["bound"] is True and sg.RRT().get_params()["max_steps"] == 5
    with pytest.raises(TypeError, match="bogus"):
        sg.plan(problem, "rrt", bogus=1)
    with pytest.raises(TypeError, match="bogus"):
        sg.planners.planner("sst", bogus=1)
    with pytest.raises(TypeError, match="unknown"):
        problem.replace(bogus=1)
    with pytest.raises(TypeError, match="unknown fields"):
        sg.montecarlo.MonteCarloReport(bogus=1)
    with pytest.raises(TypeError, match="unknown settings"):
        sg.CheckSettings().replace(bogus=1)


def test_the_declared_python_has_what_the_package_imports():
    """The package reads TOML with ``tomllib`` (standard from Python 3.11): the lowest
    Python declared in pyproject.toml must have it, and ruff must lint for that version."""
    import ast
    import tomllib
    from pathlib import Path

    root = Path(sg.__file__).parent
    meta = tomllib.loads((root.parent / "pyproject.toml").read_text())
    low = re.match(r">=\s*3\.(\d+)", meta["project"]["requires-python"])
    assert low, meta["project"]["requires-python"]
    uses_tomllib = any(
        isinstance(n, ast.Import | ast.ImportFrom)
        and any((a.name if isinstance(n, ast.Import) else n.module or "") == "tomllib"
                for a in (n.names if isinstance(n, ast.Import) else [n]))
        for p in root.rglob("*.py") for n in ast.walk(ast.parse(p.read_text())))
    if uses_tomllib:
        assert int(low.group(1)) >= 11
    assert meta["tool"]["ruff"]["target-version"] == f"py3{low.group(1)}"
