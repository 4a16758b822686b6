import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import symgbt as sg
from symgbt.errors import PolytopeError
from symgbt.geometry import (
    closest_point_halfspace,
    lift_halfspace,
    min_risk_halfspace,
    normalized_margin,
)


def hexagon(center=(20.0, 20.0), radius=5.0):
    ang = np.linspace(0, 2 * np.pi, 7)[:-1] + 0.3
    H = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    return sg.Polytope(H * 2.0, 2.0 * (H @ np.asarray(center) + radius))


@pytest.mark.parametrize(
    "H, g, match",
    [
        ([[1, 0], [0, 1]], [1, 1], r"at least d \+ 1 = 3 rows"),
        ([[1, 0], [-1, 0], [0, 1]], [1, 1, 1], "must be bounded; got a set unbounded along -e_1"),
        ([[1, 0], [-1, 0], [0, 1], [0, -1]], [1, -2, 1, 1], "must be non-empty; got an empty set"),
        ([[1, 0], [-1, 0], [0, 1], [0, -1]], [1, -1, 1, 1], "non-empty interior"),
        ([[1, 0], [0, 0], [0, 1], [-1, -1]], [1, 1, 1, 1], "no zero rows; got zero row 1"),
    ],
)
def test_bad_polytope(H, g, match):
    with pytest.raises(PolytopeError, match=match):
        sg.Polytope(H, g)


def test_bad_box():
    with pytest.raises(PolytopeError, match=r"hi must exceed lo in every coordinate; got lo\[1\]"):
        sg.Box([0, 5], [1, 5])


def test_box_and_lift():
    b = sg.Box([17, 17], [33, 33])
    assert b.contains([20, 20]) and not b.contains([10, 20])
    Hx, g = b.lift((0, 1), 4)
    assert Hx.shape == (4, 4) and np.all(Hx[:, 2:] == 0)
    assert sg.Polytope.from_dict(b.to_dict()).to_dict() == b.to_dict()
    np.testing.assert_allclose(hexagon().chebyshev_center, [20, 20], atol=1e-8)


def _separates(poly, hs, tol=1e-7):
    V = poly.vertices()
    return np.all(V @ hs.alpha <= hs.gamma + tol)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10_000))
def test_halfspaces_separate_and_min_risk_is_never_riskier(seed):
    r = np.random.default_rng(seed)
    for poly in (sg.Box([17, 17], [33, 33]), hexagon()):
        mean = r.uniform(0, 50, size=2)
        if poly.contains(mean, tol=1e-6):
            continue
        A = r.normal(size=(2, 2))
        cov = A @ A.T + 0.05 * np.eye(2)
        e = closest_point_halfspace(poly, mean)
        mr = min_risk_halfspace(poly, mean, cov)
        assert _separates(poly, e) and _separates(poly, mr)
        assert e.margin(mean) > 0 and mr.margin(mean) > 0
        np.testing.assert_allclose(np.linalg.norm(mr.alpha), 1.0)
        assert normalized_margin(mr, mean, cov) >= normalized_margin(e, mean, cov) - 1e-6


def test_min_risk_margin_is_the_mahalanobis_distance():
    box = sg.Box([17, 17], [33, 33])
    mean, cov = np.array([10.0, 8.0]), np.array([[4.0, 1.5], [1.5, 1.0]])
    mr = min_risk_halfspace(box, mean, cov)
    # Brute force over a fine grid of the boundary of the box.
    t = np.linspace(0, 1, 4001)
    side, fix = 17 + 16 * t, np.ones_like(t)
    edges = np.concatenate([np.stack([side, 17 * fix], 1), np.stack([17 * fix, side], 1),
                            np.stack([side, 33 * fix], 1), np.stack([33 * fix, side], 1)])
    d = edges - mean
    maha = np.sqrt(np.min(np.einsum("ni,ij,nj->n", d, np.linalg.inv(cov), d)))
    assert normalized_margin(mr, mean, cov) == pytest.approx(maha, rel=1e-5)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 10_000))
def test_box_closed_form_agrees_with_cvxpy(seed):
    r = np.random.default_rng(seed)
    lo = r.uniform(0, 30, 2)
    box = sg.Box(lo, lo + r.uniform(1, 15, 2))
    general = sg.Polytope(box.H, box.g)  # same set, solved by cvxpy + Clarabel
    mean = r.uniform(-5, 55, 2)
    if box.contains(mean, tol=1e-6):
        return
    A = r.normal(size=(2, 2))
    cov = A @ A.T + 0.1 * np.eye(2)
    a, b = min_risk_halfspace(box, mean, cov), min_risk_halfspace(general, mean, cov)
    assert normalized_margin(a, mean, cov) == pytest.approx(normalized_margin(b, mean, cov),
                                                            rel=1e-5, abs=1e-6)
    a, b = closest_point_halfspace(box, mean), closest_point_halfspace(general, mean)
    np.testing.assert_allclose(a.alpha, b.alpha, atol=1e-5)
    assert a.gamma == pytest.approx(b.gamma, abs=1e-4)


def test_projection_kkt_certificate():
    poly = hexagon()
    mean, cov = np.array([35.0, 12.0]), np.array([[2.0, 0.3], [0.3, 0.5]])
    hs = min_risk_halfspace(poly, mean, cov)
    prog = poly._separator
    q = np.asarray(prog.q.value)
    lam = prog.duals
    Hn, gn = poly.unit_faces
    P = np.linalg.inv(cov)
    assert np.all(lam >= -1e-8)                                   # dual feasibility
    assert np.all(Hn @ q <= gn + 1e-7)                            # primal feasibility
    np.testing.assert_allclose(lam * (Hn @ q - gn), 0, atol=1e-6)  # complementary slackness
    # Stationarity of |T(mean − q)|²: −2 P (mean − q) + Hᵀ λ = 0.
    np.testing.assert_allclose(-2 * P @ (mean - q) + Hn.T @ lam, 0, atol=1e-5)
    assert _separates(poly, hs)


def test_inside_returns_a_violated_face():
    box = sg.Box([17, 17], [33, 33])
    hs = closest_point_halfspace(box, [20, 25])
    assert hs.margin([20, 25]) == pytest.approx(-3.0)
    hs = min_risk_halfspace(hexagon(), [20, 20], np.eye(2))
    assert hs.margin([20, 20]) < 0


def test_lift_halfspace():
    hs = closest_point_halfspace(sg.Box([17, 17], [33, 33]), [10, 25])
    a, g = lift_halfspace(hs, (0, 1), 4)
    np.testing.assert_allclose(a, [-1, 0, 0, 0])
    assert g == pytest.approx(-17)


def test_shortest_path_length_around_a_block_and_through_the_workspace():
    from symgbt.geometry import shortest_path_length

    Box = sg.Box
    goal = Box([42, 42], [48, 48])
    # free: the straight line to the goal's nearest corner
    assert shortest_path_length([5, 5], goal, []) == pytest.approx(37 * np.sqrt(2))
    # one central block: around its corner (33, 17) (or (17, 33), the same by symmetry)
    block = Box([17, 17], [33, 33])
    want = np.hypot(28, 12) + np.hypot(9, 25)
    assert shortest_path_length([5, 5], goal, [block]) == pytest.approx(want, rel=1e-12)
    # a wall from the workspace's edge: the way round its left end is closed by the edge
    wall = Box([0, 20], [48, 25])
    ws = Box([0, 0], [50, 50])
    want = np.hypot(43, 15) + 22                        # (5, 5) -> (48, 20) -> (48, 42)
    assert shortest_path_length([5, 5], goal, [wall], ws) == pytest.approx(want, rel=1e-9)
    left = np.hypot(5, 15) + 5 + np.hypot(42, 17)       # round x = 0, shorter
    assert shortest_path_length([5, 5], goal, [wall]) == pytest.approx(left, rel=1e-9)
    # closed: a wall across the whole workspace
    assert shortest_path_length([5, 5], goal, [Box([0, 20], [50, 25])], ws) == np.inf


def test_an_intersection_is_built_once_and_its_bounding_box_solved_once():
    tri = sg.Polytope(np.array([[-1.0, 0.0], [0.0, -1.0], [1.0, 1.0]]), np.array([0.0, 0.0, 4.0]))
    ws = sg.Box([1.0, -5.0], [10.0, 10.0])
    a, b = tri.intersect(ws), tri.intersect(sg.Box([1.0, -5.0], [10.0, 10.0]))
    assert a is b                                   # the same content, the same polytope
    lo, hi = a.bounding_box()
    np.testing.assert_allclose(lo, [1.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(hi, [4.0, 3.0], atol=1e-9)
    lo[0] = 99.0                                    # the caller's copy, not the memo
    np.testing.assert_allclose(a.bounding_box()[0], [1.0, 0.0], atol=1e-9)
