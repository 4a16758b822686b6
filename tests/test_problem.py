import json

import numpy as np
import pytest

import symgbt as sg
from symgbt.errors import (
    DimensionError,
    InfeasibleControlError,
    InfeasibleStartError,
    InvalidGoalError,
    ProbabilityError,
)


def single(**changes):
    args = dict(
        system=sg.single_integrator(),
        start=sg.GaussianBelief([5.0, 5.0], 0.1 * np.eye(2)),
        obstacles=[sg.Box([17, 17], [33, 33])],
        goal=sg.Box([42, 42], [48, 48]),
        bounds=sg.Box([0, 0], [50, 50]),
        control_bounds=sg.Box([-10, -10], [10, 10]),
        p_safe=0.1,
    )
    args.update(changes)
    return sg.Problem(**args)


@pytest.mark.parametrize("system", sg.benchmarks.SYSTEMS)
@pytest.mark.parametrize("name", sg.benchmarks.names())
def test_suite_matches_the_design(name, system):
    p = sg.benchmarks.problem(name, system=system)
    boxes = sg.benchmarks.ENVIRONMENTS[name]
    assert [(tuple(o.lo), tuple(o.hi)) for o in p.obstacles] == [
        ((x[0], y[0]), (x[1], y[1])) for x, y in boxes
    ]
    for o in p.obstacles:  # H p <= g describes the box
        assert np.allclose(o.H @ (0.5 * (o.lo + o.hi)) <= o.g, True)
    assert p.p_safe == 0.1 and p.system.dt == 0.5 and p.substeps == 10
    assert p.risk == "uniform" and p.check == "barrier" and p.barrier_rate == 20.0
    np.testing.assert_array_equal(p.bounds.lo, [0, 0])
    np.testing.assert_array_equal(p.bounds.hi, [50, 50])
    np.testing.assert_array_equal(p.goal.lo, [42, 42])
    np.testing.assert_array_equal(p.control_bounds.hi, [10, 10])
    np.testing.assert_array_equal(p.system.C, np.eye(p.system.n_states))
    np.testing.assert_allclose(p.system.R, 0.1 * np.eye(p.system.n_states))
    np.testing.assert_allclose(p.start.Sigma, 0.1 * np.eye(p.system.n_states))
    np.testing.assert_array_equal(p.start.Lambda, 0.0)
    np.testing.assert_allclose(p.gain, sg.lqr_gain(p.system))
    n_obs = len(boxes)
    if system == "single_integrator":
        np.testing.assert_array_equal(p.start.mean, [5, 5])
        assert p.velocity_bounds is None
        assert p.n_constraints == n_obs + 4 + 4
    else:
        np.testing.assert_array_equal(p.start.mean, [5, 5, 0, 0])
        np.testing.assert_array_equal(p.velocity_bounds.hi, [10, 10])
        np.testing.assert_array_equal(p.system.G, [[0, 0], [0, 0], [1, 0], [0, 1]])
        assert p.n_constraints == n_obs + 4 + 4 + 4
    np.testing.assert_allclose(p.quantiles, -np.array(
        [__import__("scipy").special.ndtri(0.1 / p.n_constraints)] * p.n_constraints))


def test_suite_rejects_unknown_names():
    with pytest.raises(ValueError, match="name must be one of"):
        sg.benchmarks.problem("env7")
    with pytest.raises(ValueError, match="system must be one of"):
        sg.benchmarks.problem("env1", system="bicycle")


def test_figure3_variant_and_its_double_integrator_counterpart():
    p = sg.benchmarks.problem("env1", control_limit=1.0)
    np.testing.assert_array_equal(p.control_bounds.hi, [1, 1])
    # For the double integrator the feedback's spread alone exceeds U = [-1, 1]^2.
    with pytest.raises(InfeasibleControlError, match="control_bounds must leave room"):
        sg.benchmarks.problem("env1", system="double_integrator", control_limit=1.0)


def test_start_inside_an_obstacle_names_it_and_its_margin():
    with pytest.raises(InfeasibleStartError, match=r"obstacles\[0\].*h = -"):
        single(start=sg.GaussianBelief([20.0, 20.0], 0.1 * np.eye(2)))


def test_start_too_close_to_a_wall_for_its_risk():
    # Mean outside the obstacle but within c(δ)σ of it: the margin is positive, h is not.
    with pytest.raises(InfeasibleStartError, match=r"p_x >= 0: h = -.*margin 0\.5"):
        single(start=sg.GaussianBelief([0.5, 5.0], 0.1 * np.eye(2)))


def test_start_check_in_tight_mode_reports_the_total_risk():
    # x = 0.3: z = 0.3 / sqrt(0.1) = 0.95, risk 0.17 > 0.1.
    with pytest.raises(InfeasibleStartError, match="total risk below p_safe"):
        single(start=sg.GaussianBelief([0.3, 5.0], 0.1 * np.eye(2)),
               settings=sg.CheckSettings(risk="tight"))
    # x = 0.5: risk Φ(-1.58) = 0.057 fits the whole budget, which uniform risk does not give.
    single(start=sg.GaussianBelief([0.5, 5.0], 0.1 * np.eye(2)),
           settings=sg.CheckSettings(risk="tight"))


def test_goal_errors():
    with pytest.raises(InvalidGoalError, match="overlap the workspace"):
        single(goal=sg.Box([60, 60], [70, 70]))
    with pytest.raises(InvalidGoalError, match="inside obstacles"):
        single(goal=sg.Box([20, 20], [25, 25]))
    # too small for the steady-state spread: a property of the belief model, not the data
    small = single(goal=sg.Box([44, 44], [44.5, 44.5]))
    for mode in sg.models.MODES:
        with pytest.raises(InvalidGoalError, match="large enough") as exc:
            sg.models.model(small, mode).check_feasible()
        assert exc.value.parameter == "goal"


def test_input_errors():
    with pytest.raises(ProbabilityError, match="p_safe"):
        single(p_safe=1.5)
    with pytest.raises(ProbabilityError, match="p_safe"):
        single(p_safe=0.0)
    with pytest.raises(DimensionError, match="start must be a belief of dimension 2"):
        single(start=sg.GaussianBelief([5.0, 5.0, 0.0], 0.1 * np.eye(3)))
    with pytest.raises(DimensionError, match="goal must be 2-D"):
        single(goal=sg.Box([1, 1, 1], [2, 2, 2]))
    with pytest.raises(TypeError, match="bounds must be a Box"):
        single(bounds=sg.Polytope([[1, 0], [0, 1], [-1, -1]], [50, 50, 0]))
    with pytest.raises(DimensionError, match="velocity_bounds must be None"):
        single(velocity_bounds=sg.Box([-1, -1], [1, 1]))
    with pytest.raises(ValueError, match="risk must be one of"):
        sg.CheckSettings(risk="greedy")
    with pytest.raises(ValueError, match="check must be one of"):
        single(settings=sg.CheckSettings(check="sparse"))
    with pytest.raises(TypeError, match="settings must be a CheckSettings"):
        single(settings={"substeps": 5})
    with pytest.raises(DimensionError, match="gain"):
        single(gain=np.zeros((2, 3)))


def test_round_trip_and_replace():
    p = sg.benchmarks.problem("env4", system="double_integrator")
    data = sg.io.problem_to_dict(p)
    q = sg.io.problem_from_dict(json.loads(json.dumps(data)))
    assert sg.io.problem_to_dict(q) == data
    r = p.replace(check="dense", substeps=20)
    assert r.check == "dense" and r.barrier_rate == 40.0  # the default λ follows m
    assert p.replace(barrier_rate=1.0).barrier_rate == 1.0
    with pytest.raises(TypeError, match="unknown arguments"):
        p.replace(colour="red")


def test_errors_carry_the_parameter_they_are_about():
    cases = {
        "start": dict(start=sg.GaussianBelief([20.0, 20.0], 0.1 * np.eye(2))),
        "p_safe": dict(p_safe=1.5),
        "goal": dict(goal=sg.Box([60, 60], [70, 70])),
        "risk": lambda: sg.CheckSettings(risk="greedy"),
        "substeps": lambda: single(settings=sg.CheckSettings().replace(substeps=0)),
        "gain": dict(gain=np.zeros((2, 3))),
        "obstacles[1]": dict(obstacles=[sg.Box([17, 17], [33, 33]), sg.Box([1, 1, 1], [2, 2, 2])]),
        "control_bounds": dict(control_bounds=sg.Box([-1], [1])),
        "system": dict(system="single_integrator"),
    }
    for parameter, change in cases.items():
        with pytest.raises(sg.errors.SymgbtError) as exc:
            change() if callable(change) else single(**change)
        assert exc.value.parameter == parameter, (parameter, str(exc.value))


def test_no_vertex_enumeration_on_the_goal_checks():
    """A goal inside a general polytope obstacle is found by linear programs."""
    hexagon = sg.Polytope([[1, 0], [-1, 0], [0, 1], [0, -1], [1, 1], [-1, -1]],
                          [30, -10, 30, -10, 55, -25])
    with pytest.raises(InvalidGoalError, match=r"inside obstacles\[0\]"):
        single(obstacles=[hexagon], goal=sg.Box([20, 20], [25, 25]))
    single(obstacles=[hexagon], goal=sg.Box([26, 26], [34, 34]))  # partly outside: fine


def test_the_check_settings_live_apart_from_the_question():
    """How a problem is checked is a CheckSettings; the old keywords still work, with a
    deprecation naming the replacement; replace() changes a setting without touching the
    question, and a default barrier rate follows the sub-steps."""
    p = single(settings=sg.CheckSettings(substeps=5, risk="tight"))
    assert (p.substeps, p.risk, p.check) == (5, "tight", "barrier")
    assert p.barrier_rate == pytest.approx(5 / p.system.dt)
    with pytest.warns(DeprecationWarning, match=r"settings=sg.CheckSettings\(substeps=...\)"):
        old = single(substeps=5)
    assert old.settings == sg.CheckSettings(substeps=5)
    q = p.replace(substeps=20)
    assert q.settings == sg.CheckSettings(substeps=20, risk="tight")
    assert q.barrier_rate == pytest.approx(20 / p.system.dt)
    assert q.start is p.start and q.obstacles == p.obstacles and q.goal is p.goal
    fixed = p.replace(barrier_rate=3.0).replace(substeps=40)
    assert fixed.barrier_rate == 3.0
    # a model takes other settings without another problem
    m = sg.models.model(p, "ct", settings=p.settings.replace(check="dense", risk="uniform"))
    assert m.problem is p and m.settings.check == "dense" and m.substeps == 5
    data = sg.io.problem_to_dict(q)
    back = sg.io.problem_from_dict(data)
    assert back.settings == q.settings and back.replace(substeps=10).barrier_rate == 20.0
