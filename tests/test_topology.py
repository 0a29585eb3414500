"""Tests of knotlab.topology: knot types of parametric curves (closed and open, rotated, noisy, coarsely
sampled), closures, linking numbers, slip knots, bad input and the command line."""

from __future__ import annotations

import json
import subprocess
import sys
from itertools import permutations
from math import comb
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from knotlab import topology
from knotlab.topology import (
    KnotReport,
    SlipReport,
    TopologyError,
    analyse,
    bight_apex,
    close_curve,
    linking_number,
    slip_knot_test,
)

TWO_PI = 2 * np.pi
FIXTURES = Path(__file__).resolve().parent / "fixtures"  # small curves measured in the sim


# ---------------------------------------------------------------------------------------------------
# Expected invariants, from the textbook formulas (Rolfsen, Knots and Links; Lickorish, ch. 6)


def _poly_mul(a: list[int], b: list[int]) -> list[int]:
    out = [0] * (len(a) + len(b) - 1)
    for i, x in enumerate(a):
        for j, y in enumerate(b):
            out[i + j] += x * y
    return out


def _poly_div(num: list[int], den: list[int]) -> list[int]:
    """Exact division of integer polynomials (lowest degree first); the remainder must be zero."""
    num, quot = list(num), [0] * (len(num) - len(den) + 1)
    for k in range(len(quot) - 1, -1, -1):
        quot[k], rem = divmod(num[k + len(den) - 1], den[-1])
        assert rem == 0
        for j, d in enumerate(den):
            num[k + j] -= quot[k] * d
    assert not any(num)
    return quot


def _t_power_minus_one(k: int) -> list[int]:
    return [-1] + [0] * (k - 1) + [1]


def torus_alexander(p: int, q: int) -> tuple[int, ...]:
    """Δ of the torus knot T(p, q): (t^pq - 1)(t - 1) / ((t^p - 1)(t^q - 1))."""
    num = _poly_mul(_t_power_minus_one(p * q), [-1, 1])
    return tuple(_poly_div(num, _poly_mul(_t_power_minus_one(p), _t_power_minus_one(q))))


def seifert_alexander(v: list[list[int]]) -> tuple[int, ...]:
    """Δ = det(V - t V^T) of a 2x2 Seifert matrix, normalised to a positive constant term."""
    (a, b), (c, d) = v
    # entries of V - tV^T as (constant, t) pairs
    m = [[(a, -a), (b, -c)], [(c, -b), (d, -d)]]
    det = [
        x - y
        for x, y in zip(
            _poly_mul(list(m[0][0]), list(m[1][1])), _poly_mul(list(m[0][1]), list(m[1][0])), strict=True
        )
    ]
    return tuple(det if det[0] > 0 else [-x for x in det])


def determinant_of(alexander: tuple[int, ...]) -> int:
    return abs(sum(c * (-1) ** k for k, c in enumerate(alexander)))


TREFOIL = torus_alexander(2, 3)
FIGURE_EIGHT = seifert_alexander([[-1, 1], [0, 1]])
CINQUEFOIL = torus_alexander(2, 5)
T35 = torus_alexander(3, 5)


def test_expected_polynomials_from_the_formulas() -> None:
    assert TREFOIL == (1, -1, 1) == seifert_alexander([[-1, 1], [0, -1]])
    assert FIGURE_EIGHT == (1, -3, 1)
    assert CINQUEFOIL == (1, -1, 1, -1, 1)
    assert T35 == (1, -1, 0, 1, -1, 1, 0, -1, 1)  # degree (p-1)(q-1) = 8
    assert [determinant_of(a) for a in (TREFOIL, FIGURE_EIGHT, CINQUEFOIL, T35)] == [3, 5, 5, 1]


# ---------------------------------------------------------------------------------------------------
# Curves


def _angles(n: int, phase: float = 0.0) -> np.ndarray:
    return phase + np.linspace(0.0, TWO_PI, n, endpoint=False)


def trefoil(n: int, phase: float = 0.0) -> np.ndarray:
    t = _angles(n, phase)
    return np.c_[np.sin(t) + 2 * np.sin(2 * t), np.cos(t) - 2 * np.cos(2 * t), -np.sin(3 * t)]


def figure_eight(n: int, phase: float = 0.0) -> np.ndarray:
    t = _angles(n, phase)
    return np.c_[(2 + np.cos(2 * t)) * np.cos(3 * t), (2 + np.cos(2 * t)) * np.sin(3 * t), np.sin(4 * t)]


def torus_curve(p: int, q: int, n: int, phase: float = 0.0) -> np.ndarray:
    """p times round the torus's axis, q times round its tube (a knot when gcd(p, q) = 1)."""
    t = _angles(n, phase)
    return np.c_[(2 + np.cos(q * t)) * np.cos(p * t), (2 + np.cos(q * t)) * np.sin(p * t), -np.sin(q * t)]


def wiggly_circle(n: int, seed: int = 0) -> np.ndarray:
    """Random radius and height over the angle: one point per angle, so an unknot however it wiggles."""
    rng = np.random.default_rng(seed)
    th, k = _angles(n), np.arange(1, 10)

    def wave() -> np.ndarray:
        w = np.sin(np.outer(th, k) + rng.uniform(0, TWO_PI, k.size)) @ rng.uniform(-1, 1, k.size)
        return w / np.abs(w).max()

    r = 2 + 1.5 * wave()
    return np.c_[r * np.cos(th), r * np.sin(th), 4 * wave()]


def coil(turns: int, n: int) -> np.ndarray:
    """A helix closed down its own axis: rises monotonically, then drops straight, so an unknot."""
    th = np.linspace(0, TWO_PI * turns, n)
    helix = np.c_[np.cos(th), np.sin(th), 0.6 * th / TWO_PI]
    axis = np.c_[np.zeros(8), np.zeros(8), np.linspace(helix[-1, 2], 0, 8)]
    return np.vstack([helix, axis])


def curly(n: int, loops: int = 7) -> np.ndarray:
    """A circle with small curls: seen from above, a diagram of Reidemeister-I kinks only."""
    t, k = _angles(n), loops + 1
    return np.c_[np.cos(t) + 0.25 * np.cos(k * t), np.sin(t) + 0.25 * np.sin(k * t), 0.3 * np.sin(k * t)]


def open_arc(closed: np.ndarray, pull: float = 1.5) -> np.ndarray:
    """Cut a closed curve at its point farthest from the centroid and pull both ends outward.

    Nothing lies beyond that point, so closing the rope far away gives back the closed curve's knot.
    """
    centre = closed.mean(0)
    k = int(np.argmax(np.linalg.norm(closed - centre, axis=1)))
    u = closed[k] - centre
    u /= np.linalg.norm(u)
    tau = closed[(k + 1) % len(closed)] - closed[k - 1]
    tau -= (tau @ u) * u
    tau /= np.linalg.norm(tau)
    arc = np.roll(closed, -(k + 1), axis=0)[:-1]
    s = np.linspace(pull, 0, 4, endpoint=False)[:, None]
    return np.vstack([arc[0] + s * (u + 0.5 * tau), arc, arc[-1] + s[::-1] * (u - 0.5 * tau)])


def rotation(seed: int) -> np.ndarray:
    q, r = np.linalg.qr(np.random.default_rng(seed).standard_normal((3, 3)))
    q = q * np.sign(np.diag(r))
    return q * np.linalg.det(q)  # a rotation, not a reflection (which would mirror the curve)


def jiggle(curve: np.ndarray, seed: int, noise: float = 0.02) -> np.ndarray:
    """Randomly rotated, with small Gaussian noise (about 0.5 % of the curve's size)."""
    rng = np.random.default_rng(seed)
    return curve @ rotation(seed).T + rng.normal(0, noise, curve.shape)


def resample(poly: np.ndarray, n: int) -> np.ndarray:
    """n points evenly spaced along a polyline (as a simulated rope's links are)."""
    s = np.r_[0, np.cumsum(np.linalg.norm(np.diff(poly, axis=0), axis=1))]
    q = np.linspace(0, s[-1], n)
    return np.stack([np.interp(q, s, poly[:, k]) for k in range(3)], axis=1)


# ---------------------------------------------------------------------------------------------------
# Knot types of closed and open curves

KNOTS = {
    "trefoil": (lambda: trefoil(40), TREFOIL, "trefoil"),
    "figure-eight": (lambda: figure_eight(50), FIGURE_EIGHT, "figure-eight"),
    "cinquefoil T(2,5)": (lambda: torus_curve(2, 5, 50), CINQUEFOIL, "other"),
    "torus T(3,5), determinant 1": (lambda: torus_curve(3, 5, 60), T35, "other"),
    "wiggly circle": (lambda: wiggly_circle(60), (1,), "unknot"),
    "coil of six turns": (lambda: coil(6, 60), (1,), "unknot"),
    "curly circle": (lambda: curly(60), (1,), "unknot"),
}


@pytest.mark.parametrize("name", KNOTS)
@pytest.mark.parametrize("form", ["closed", "open sphere", "open tangent"])
def test_knot_types(name: str, form: str) -> None:
    make, alexander, knot = KNOTS[name]
    for seed in range(3):
        curve = jiggle(make(), seed)
        if form == "closed":
            report = analyse(curve, closed=True, seed=seed)
        else:
            report = analyse(open_arc(curve), seed=seed, closure=form.split()[1])
        assert report.alexander == alexander, (seed, report)
        assert report.knot == knot
        assert report.determinant == determinant_of(alexander)
        assert report.projections == 9 and report.agreement == 1.0


def test_unknot_test_curves_have_many_crossings() -> None:
    """The unknots above are only a test if their diagrams are busy."""
    for make in (lambda: wiggly_circle(60), lambda: coil(6, 60), lambda: curly(60)):
        counts = [analyse(make(), closed=True, projections=1, seed=s).crossings for s in range(12)]
        assert max(counts) >= 7, counts


def test_closed_curve_may_repeat_its_first_point() -> None:
    curve = trefoil(40)
    assert analyse(np.vstack([curve, curve[:1]]), closed=True).alexander == TREFOIL


def test_random_closure_votes_over_closures() -> None:
    report = analyse(open_arc(trefoil(60), pull=3.0), closure="random", projections=15)
    assert report.determinant == 3 and report.knot == "trefoil"
    assert report.projections == 15 and report.agreement >= 0.6


def test_report_to_dict_is_json() -> None:
    report = analyse(trefoil(40), closed=True)
    data = json.loads(json.dumps(report.to_dict()))
    assert data == {
        "determinant": 3,
        "alexander": [1, -1, 1],
        "knot": "trefoil",
        "crossings": report.crossings,
        "projections": 9,
        "agreement": 1.0,
    }
    assert isinstance(report, KnotReport)


@settings(max_examples=25, deadline=None)
@given(
    st.lists(st.floats(-1, 1), min_size=4, max_size=4).filter(lambda q: np.linalg.norm(q) > 0.1),
    st.booleans(),
)
def test_trefoil_determinant_is_rotation_invariant(quaternion: list[float], closed: bool) -> None:
    w, x, y, z = np.asarray(quaternion) / np.linalg.norm(quaternion)
    rot = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
    curve = trefoil(48)
    if not closed:
        curve = open_arc(curve)
    assert analyse(curve @ rot.T, closed=closed).determinant == 3


@settings(max_examples=25, deadline=None)
@given(st.integers(24, 200), st.floats(0, TWO_PI), st.integers(0, 2**16))
def test_trefoil_determinant_is_sampling_invariant(n: int, phase: float, seed: int) -> None:
    report = analyse(trefoil(n, phase), closed=True, seed=seed)
    assert report.determinant == 3 and report.alexander == TREFOIL


@settings(max_examples=20, deadline=None)
@given(st.integers(20, 120), st.integers(0, 2**16))
def test_every_projection_of_a_random_polygon_agrees(n: int, seed: int) -> None:
    """A closed polygon has one knot type: all its projections must give one polynomial."""
    polygon = np.cumsum(np.random.default_rng(seed).standard_normal((n, 3)), axis=0)
    report = analyse(polygon, closed=True, projections=6, seed=seed)
    assert report.agreement == 1.0
    assert len({analyse(polygon, closed=True, projections=1, seed=s).alexander for s in range(4)}) == 1


def test_curve_passing_through_itself_is_rejected() -> None:
    """A flat figure-of-eight crosses itself at one point: no projection can decide over or under."""
    t = _angles(40, 0.1)
    lemniscate = np.c_[np.sin(t), np.sin(t) * np.cos(t), np.zeros_like(t)]
    with pytest.raises(TopologyError, match="touches"):
        analyse(lemniscate, closed=True)


def _segments(
    *pairs: tuple[tuple[float, float, float], tuple[float, float, float]],
) -> tuple[np.ndarray, ...]:
    start = np.array([p for p, _ in pairs], dtype=float)
    end = np.array([q for _, q in pairs], dtype=float)
    return start, end


@pytest.mark.parametrize(
    "other, regular",
    [
        (((1, -1, 1), (1, 1, 1)), True),  # a clean crossing, passing over
        (((1, -1, 1), (1, 0, 1)), False),  # ends on the first segment
        (((0, -1, 1), (0, 1, 1)), False),  # passes through its vertex
        (((1, 0, 1), (3, 0, 1)), False),  # overlaps it, parallel
        (((1, 0.5, 1), (3, 0.5, 1)), True),  # parallel beside it: no crossing, no trouble
        (((1, -1, 0), (1, 1, 0)), False),  # crosses at the same height: the strands touch
    ],
)
def test_irregular_projections_are_refused(other: tuple, regular: bool) -> None:
    a0, a1 = _segments(((0, 0, 0), (2, 0, 0)))
    b0, b1 = _segments(other)
    found = topology._crossings(a0, a1, b0, b1, np.ones((1, 1), dtype=bool), tol=1e-9)
    assert (found is not None) == regular
    if found is not None:
        assert len(found.ia) == (1 if other[0][1] < 0 else 0)


def _strand_through_a_turn(handedness: int) -> np.ndarray:
    """A rope whose one end runs up through a helical turn made further along it (the turn of a
    hand that held the strand between its pads and let its turn slide off): open, left end first."""

    def line(a, b, n=20):
        return np.linspace(a, b, n, endpoint=False)

    strand = np.vstack(
        [
            line([0.001, 0, -0.3], [0, 0, 0.3]),  # the end, up through the turn's axis
            line([0, 0, 0.3], [0, 0.3, 0.3]),
            line([0, 0.3, 0.3], [0, 0.3, -0.5]),  # down to the box and back up
            line([0, 0.3, -0.5], [-0.3, 0.02, -0.5]),
            line([-0.3, 0.02, -0.5], [-0.1, 0.012, 0.05], 10),
            line([-0.1, 0.012, 0.05], [-0.02, 0, 0.0], 10),
        ]
    )
    th = np.linspace(0, 2 * np.pi, 60, endpoint=False)
    turn = np.stack([-0.02 * np.cos(th), handedness * 0.02 * np.sin(th), 0.008 * th / (2 * np.pi)], 1)
    tail = np.vstack([line([-0.02, 0, 0.008], [-0.1, -0.012, -0.04], 10), [[-0.1, -0.05, -0.45]]])
    return np.vstack([strand, turn, tail])


def test_a_strand_through_a_turn_is_a_trefoil_for_one_handedness_only() -> None:
    # a turn knots a strand threaded through it for one handedness only (docs/motions.md, fourth round)
    assert analyse(_strand_through_a_turn(-1)).knot == "trefoil"
    assert analyse(_strand_through_a_turn(+1)).knot == "unknot"


# ---------------------------------------------------------------------------------------------------
# Exact polynomial determinant


def _reference_det_poly(a0: np.ndarray, a1: np.ndarray) -> list[int]:
    """det(A0 + t A1) by the Leibniz formula on (constant, t) polynomials: slow but obviously right."""
    m = len(a0)
    out = [0] * (m + 1)
    for perm in permutations(range(m)):
        sign = 1
        for i in range(m):
            for j in range(i + 1, m):
                if perm[i] > perm[j]:
                    sign = -sign
        term = [sign]
        for i, j in enumerate(perm):
            term = _poly_mul(term, [int(a0[i, j]), int(a1[i, j])])
        out = [x + y for x, y in zip(out, term, strict=True)]
    return out


def test_det_poly_matches_the_leibniz_formula() -> None:
    rng = np.random.default_rng(0)
    for m in range(1, 6):
        for _ in range(20):
            a0, a1 = rng.integers(-3, 4, (2, m, m))
            assert topology._det_poly(a0, a1) == _reference_det_poly(a0, a1)


def test_det_poly_with_a_singular_shift() -> None:
    """The stevedore knot's Δ = 2t^2 - 5t + 2 vanishes at t = 2, where the solver first shifts to."""
    a0 = np.array([[2, 0], [0, -1]])
    a1 = np.array([[-1, 0], [0, 2]])  # det = (2 - t)(2t - 1)
    assert topology._det_poly(a0, a1) == [-2, 5, -2]


def test_det_poly_with_large_coefficients() -> None:
    """Coefficients beyond two primes' product need more primes (CRT)."""
    m = 12
    a0 = np.diag(np.full(m, 1000))
    a1 = np.diag(np.full(m, 999))
    expected = [comb(m, k) * 1000 ** (m - k) * 999**k for k in range(m + 1)]  # (1000 + 999t)^12
    assert topology._det_poly(a0, a1) == expected


# ---------------------------------------------------------------------------------------------------
# Closures


def test_close_curve_sphere_goes_far_and_keeps_the_rope() -> None:
    rope = open_arc(trefoil(60))
    closed = close_curve(rope)
    np.testing.assert_array_equal(closed[: len(rope)], rope)
    size = np.linalg.norm(rope - rope.mean(0), axis=1).max()
    assert np.linalg.norm(closed[len(rope) :] - rope.mean(0), axis=1).min() > 5 * size
    # consecutive closure points are chords of a far sphere, none long enough to cut back inside
    assert np.linalg.norm(np.diff(closed[len(rope) :], axis=0), axis=1).max() < 0.2 * 10 * size


def test_close_curve_tangent_leaves_along_the_end_tangents() -> None:
    rope = open_arc(trefoil(60))
    closed = close_curve(rope, method="tangent")
    out_start = closed[-1] - rope[0]  # the ray back to the first point
    out_end = closed[len(rope)] - rope[-1]
    for ray, tangent in ((out_start, rope[0] - rope[3]), (out_end, rope[-1] - rope[-4])):
        assert ray @ tangent / np.linalg.norm(ray) / np.linalg.norm(tangent) > 1 - 1e-9


def test_close_curve_rejects_unknown_method() -> None:
    with pytest.raises(TopologyError, match="method"):
        close_curve(trefoil(40), method="random")
    with pytest.raises(TopologyError, match="closure"):
        analyse(trefoil(40), closure="far")


# ---------------------------------------------------------------------------------------------------
# Linking numbers


def circle(centre: tuple[float, float, float], axis_a: tuple, axis_b: tuple, n: int = 40) -> np.ndarray:
    t = _angles(n)
    return np.asarray(centre) + np.outer(np.cos(t), axis_a) + np.outer(np.sin(t), axis_b)


def gauss_linking_integral(a: np.ndarray, b: np.ndarray) -> float:
    """(1/4π) ∮∮ (r_a - r_b) · (dr_a × dr_b) / |r_a - r_b|^3 by the midpoint rule."""
    da, db = np.roll(a, -1, 0) - a, np.roll(b, -1, 0) - b
    ma, mb = a + da / 2, b + db / 2
    r = ma[:, None] - mb[None]
    cross = np.cross(da[:, None], db[None])
    return float(((r * cross).sum(-1) / np.linalg.norm(r, axis=-1) ** 3).sum() / (4 * np.pi))


def test_hopf_link() -> None:
    a = circle((0, 0, 0), (1, 0, 0), (0, 1, 0))
    b = circle((1, 0, 0), (1, 0, 0), (0, 0, 1))
    lk = linking_number(a, b)
    assert abs(lk) == 1
    assert lk == round(
        gauss_linking_integral(
            resample(np.vstack([a, a[:1]]), 400)[:-1], resample(np.vstack([b, b[:1]]), 400)[:-1]
        )
    )
    assert linking_number(a, b[::-1]) == -lk
    assert linking_number(b, a) == lk
    for seed in range(5):
        rot = rotation(seed)
        assert linking_number(a @ rot.T, b @ rot.T, seed=seed) == lk


def test_split_rings_do_not_link() -> None:
    a = circle((0, 0, 0), (1, 0, 0), (0, 1, 0))
    assert linking_number(a, circle((3, 0, 0), (1, 0, 0), (0, 0, 1))) == 0
    assert linking_number(a, circle((0, 0, 0.5), (2, 0, 0), (0, 2, 0))) == 0  # stacked, not threaded


def test_torus_link_2_4() -> None:
    t = _angles(80)
    loops = [
        np.c_[
            (2 + np.cos(2 * t + k * np.pi)) * np.cos(t),
            (2 + np.cos(2 * t + k * np.pi)) * np.sin(t),
            np.sin(2 * t + k * np.pi),
        ]
        for k in (0, 1)
    ]
    lk = linking_number(*loops)
    assert abs(lk) == 2
    assert lk == round(gauss_linking_integral(*loops))


def test_touching_loops_are_rejected() -> None:
    a = circle((0, 0, 0), (1, 0, 0), (0, 1, 0))
    with pytest.raises(TopologyError, match="touch"):
        linking_number(a, a + 0.0)


# ---------------------------------------------------------------------------------------------------
# Slip knots: a slipped overhand built from the trefoil above, cut open at its lobe tip t = π

_CUT = 0.25  # half-width, in the trefoil's parameter, of the lobe tip cut away
_TURN_M = 0.5  # radius of the turn from the knot into a tail
_GAP = 0.2  # between the bight's two strands (the trefoil's strands cross 1.45 apart in height)
_BIGHT_START = np.pi / 3 + TWO_PI  # the lobe tip between the 4th and 5th crossings passed
_MIRROR = np.array([-1.0, 1.0, -1.0])  # the trefoil is symmetric under this half turn, t -> 2π - t


def _trefoil_at(t: np.ndarray | float) -> np.ndarray:
    t = np.asarray(t, float)
    return np.stack([np.sin(t) + 2 * np.sin(2 * t), np.cos(t) - 2 * np.cos(2 * t), -np.sin(3 * t)], -1)


def _tail_into_standing_part(length: float, n: int = 40) -> np.ndarray:
    """The standing end (far tip first): straight, then a clockwise turn into the trefoil at t = π + cut,
    level at that point's height, staying right of the cut so it never meets the other end."""
    t0 = np.pi + _CUT
    p = _trefoil_at(t0)
    tangent = np.array([np.cos(t0) + 4 * np.cos(2 * t0), -np.sin(t0) + 4 * np.sin(2 * t0)])
    heading = tangent / np.linalg.norm(tangent)
    centre = p[:2] + _TURN_M * np.array([heading[1], -heading[0]])
    a_end = np.arctan2(*(p[:2] - centre)[::-1])
    a = np.linspace(a_end + np.radians(100), a_end, n)
    arc = np.c_[centre[0] + _TURN_M * np.cos(a), centre[1] + _TURN_M * np.sin(a), np.full(n, p[2])]
    back = np.array([-np.sin(a[0]), np.cos(a[0])])  # opposite to the heading at the start of the turn
    s = np.linspace(length, 0, n, endpoint=False)[:, None]
    line = np.c_[arc[0, :2] + s * back, np.full(n, p[2])]
    return np.vstack([line, arc[:-1]])


def overhand(bight: float = 6.0, standing: float = 3.0) -> np.ndarray:
    """Open overhand: standing end, trefoil from t = π + cut to 3π - cut, working end (mirror image)."""
    main = _trefoil_at(np.linspace(np.pi + _CUT, 3 * np.pi - _CUT, 300))
    working = (_tail_into_standing_part(bight) * _MIRROR)[::-1]
    return np.vstack([_tail_into_standing_part(standing), main, working])


def slipped_overhand(lift: float = 0.0, tail: float = 3.0) -> np.ndarray:
    """The overhand whose working end, from the lobe tip before its last two crossings, is doubled:
    it runs out to the apex, turns, and comes back beside itself, then leaves radially as the tail.

    lift > 0 raises the doubled part above the loop (a bight laid over, not threaded: the control).
    """
    working = (_tail_into_standing_part(6.0) * _MIRROR)[::-1]
    standing = np.vstack(
        [
            _tail_into_standing_part(3.0),
            _trefoil_at(np.linspace(np.pi + _CUT, _BIGHT_START, 200, endpoint=False)),
        ]
    )
    out = np.vstack([_trefoil_at(np.linspace(_BIGHT_START, 3 * np.pi - _CUT, 120)), working])
    if lift:
        along = np.r_[0, np.cumsum(np.linalg.norm(np.diff(out, axis=0), axis=1))]
        out[:, 2] += lift * np.clip(along / 0.8, 0, 1)  # rises within the lobe, where nothing crosses
    tangent = np.gradient(out, axis=0)
    right = np.c_[tangent[:, 1], -tangent[:, 0], np.zeros(len(out))]
    right /= np.linalg.norm(right, axis=1, keepdims=True)  # outward at the lobe tips
    back = (out + _GAP * right)[::-1]
    a = np.linspace(0, np.pi, 9)[1:-1, None]
    heading = tangent[-1] / np.linalg.norm(tangent[-1])
    turn = out[-1] + 0.5 * _GAP * ((1 - np.cos(a)) * right[-1] + np.sin(a) * heading)
    radial = np.array([np.cos(np.pi / 6), np.sin(np.pi / 6), 0.0])  # the lobe tip at t = π/3 points here
    tail_pts = back[-1] + np.linspace(0, tail, 30)[1:, None] * radial
    return np.vstack([standing, out, turn, back, tail_pts])


def draped_bight(n: int = 120) -> np.ndarray:
    """An unknotted rope: a long U with wavy legs that never cross seen from above."""
    s = np.linspace(-1, 1, n)
    return np.c_[4 * np.sin(2.5 * s), 6 * s**2, 0.8 * np.sin(5 * s)]


@pytest.mark.parametrize("points", [100, 150])
def test_slipped_overhand_is_a_slip_knot(points: int) -> None:
    for seed in range(3):
        rope = jiggle(resample(slipped_overhand(), points), seed, noise=0.01)
        report = slip_knot_test(rope, seed=seed)
        assert isinstance(report, SlipReport)
        assert report.whole.determinant == 1 and report.whole.knot == "unknot"
        assert report.cut.determinant == 3 and report.cut.knot == "trefoil"
        assert report.is_slip and report.cut_end == 0
        # from the other end: the first piece tried (the tail's) is unknotted, the second is the knot
        flipped = slip_knot_test(rope[::-1], seed=seed)
        assert flipped.is_slip and flipped.cut_end == points - 1
        assert flipped.apex_index == points - 1 - report.apex_index


def test_slip_knot_apex_is_the_bight_tip() -> None:
    rope = resample(slipped_overhand(), 150)
    apex = bight_apex(rope)
    tip = int(np.argmin(np.linalg.norm(rope - np.array([-5.4, -7.3, 0.0]), axis=1)))  # drawn by hand
    assert abs(apex - tip) <= 2
    assert slip_knot_test(rope, apex_index=apex).is_slip


def test_plain_overhand_is_knotted_but_no_slip_knot() -> None:
    rope = jiggle(resample(overhand(), 120), 1, noise=0.01)
    report = slip_knot_test(rope)
    assert report.whole.determinant == 3 and report.whole.knot == "trefoil"
    assert not report.is_slip
    assert report.cut.determinant == 1  # cut at the apex the overhand falls apart (rope-physics.md)


def test_bight_laid_over_the_loop_is_no_slip_knot() -> None:
    rope = jiggle(resample(slipped_overhand(lift=3.0), 120), 2, noise=0.01)
    report = slip_knot_test(rope)
    assert report.whole.knot == "unknot" and report.cut.knot == "unknot"
    assert not report.is_slip


def test_unknotted_rope_with_a_bight_is_no_slip_knot() -> None:
    report = slip_knot_test(jiggle(draped_bight(), 3))
    assert report.whole.knot == "unknot" and report.cut.knot == "unknot" and not report.is_slip
    assert json.loads(json.dumps(report.to_dict()))["is_slip"] is False


def test_slip_knot_test_rejects_an_end_as_apex() -> None:
    with pytest.raises(TopologyError, match="apex_index"):
        slip_knot_test(draped_bight(), apex_index=0)


# ---------------------------------------------------------------------------------------------------
# Bad input

BAD = {
    "too few points": np.zeros((3, 3)),
    "two columns": np.zeros((10, 2)),
    "one dimension": np.zeros(30),
    "three dimensions": np.zeros((10, 3, 1)),
    "NaN": np.where(np.eye(10, 3) > 0, np.nan, trefoil(10)),
    "infinite": np.where(np.eye(10, 3) > 0, np.inf, trefoil(10)),
    "integers": np.arange(30).reshape(10, 3),
    "booleans": np.ones((10, 3), dtype=bool),
    "complex": trefoil(10).astype(complex),
    "strings": np.array([["a", "b", "c"]] * 10),
    "ragged": [[0.0, 1.0, 2.0], [1.0, 2.0]] * 3,
    "one point repeated": np.ones((10, 3)),
}


@pytest.mark.parametrize("name", BAD)
def test_bad_input_raises_topology_error(name: str) -> None:
    with pytest.raises(TopologyError):
        analyse(BAD[name])
    with pytest.raises(ValueError):  # a TopologyError is a ValueError
        close_curve(BAD[name])
    with pytest.raises(TopologyError):
        linking_number(BAD[name], trefoil(10))
    with pytest.raises(TopologyError):
        slip_knot_test(BAD[name])


def test_float_lists_and_float32_are_accepted() -> None:
    assert analyse(trefoil(40).tolist(), closed=True).determinant == 3
    assert analyse(trefoil(40).astype(np.float32), closed=True).determinant == 3


def test_projections_must_be_positive() -> None:
    with pytest.raises(TopologyError, match="projections"):
        analyse(trefoil(40), projections=0)


# ---------------------------------------------------------------------------------------------------
# Command line


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "knotlab.topology", *args], capture_output=True, text=True, timeout=60
    )


def test_cli_prints_one_json_report(tmp_path) -> None:
    path = tmp_path / "rope.npy"
    np.save(path, open_arc(trefoil(60)))
    done = _cli(str(path))
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)  # the whole of stdout is one JSON object
    assert report["determinant"] == 3 and report["alexander"] == [1, -1, 1] and report["knot"] == "trefoil"
    assert isinstance(report["crossings"], int)
    closed = tmp_path / "eight.npy"
    np.save(closed, figure_eight(50))
    done = _cli(str(closed), "--closed", "--projections", "3", "--closure", "tangent")
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout) | {"crossings": 0} == {
        "determinant": 5,
        "alexander": [1, -3, 1],
        "knot": "figure-eight",
        "crossings": 0,
        "projections": 3,
        "agreement": 1.0,
    }


@pytest.mark.parametrize("content", ["missing", "text", "npz", "shape", "integers", "nan"])
def test_cli_bad_file_exits_2_with_one_line(tmp_path, content: str) -> None:
    path = tmp_path / "curve.npy"
    if content == "text":
        path.write_text("not an array\n")
    elif content == "npz":
        np.savez(path, trefoil(10))
        path = tmp_path / "curve.npy.npz"
    elif content == "shape":
        np.save(path, np.zeros((10, 2)))
    elif content == "integers":
        np.save(path, np.arange(30).reshape(10, 3))
    elif content == "nan":
        np.save(path, np.full((10, 3), np.nan))
    done = _cli(str(path))
    assert done.returncode == 2
    assert done.stdout == ""
    assert len(done.stderr.strip().splitlines()) == 1 and "Traceback" not in done.stderr
    assert done.stderr.startswith("knotlab.topology: error:")


def test_cli_help() -> None:
    done = _cli("--help")
    assert done.returncode == 0
    for word in ("--closed", "--projections", "--closure", "tangent"):
        assert word in done.stdout


def test_a_knot_reading_that_rests_on_an_open_end_is_not_robust() -> None:
    """A rope whose end lay across a bight draped over the table edge after the judge's tug (motion
    search candidate 78, docs/judge.md "Ends"): two closures read trefoil, the third and every
    reading with 3 points cut off each end read unknot. A real knot reads the same every way."""
    fooled = np.load(FIXTURES / "end_across_a_bight.npy", allow_pickle=False)
    assert topology.analyse(fooled).knot == "trefoil"  # what the judge's single reading saw
    report = topology.robust_knot(fooled, trim=3)
    assert not report.robust and report.readings["random/trim0"] == "unknot"
    assert report.readings["sphere/trim3"] == "unknot"
    from knotlab.sim.rope import prebuilt_curve, resample_chain

    for kind, knot in (("overhand", "trefoil"), ("loop", "unknot"), ("overhand-control", "unknot")):
        joints = resample_chain(prebuilt_curve(kind).points, 80, 0.015)
        assert topology.robust_knot(joints, trim=3).knot == knot, kind
    with pytest.raises(topology.TopologyError, match="too short"):
        topology.robust_knot(fooled[:8], trim=3)


def test_slipped_ends_tell_a_slipped_overhand_from_a_knot_and_a_straight_rope() -> None:
    """A slipped overhand is slipped from one end only, over the rope of its bight; a knotted rope and
    a straight one are slipped from neither (a bow, slipped from both, is read in the world's tests)."""
    from knotlab.sim.rope import prebuilt_curve
    from knotlab.topology import slipped_ends

    curve = prebuilt_curve("slipped-overhand")
    pts = curve.points[:: max(1, len(curve.points) // 150)]
    slipped = slipped_ends(pts, stride=2, projections=5, seed=1)
    # a run of one or two cut points is a projection's noise (the judge asks for 6 cm of rope)
    runs = {end: slipped.bight(end) for end in ("first", "last")}
    sides = [end for end, r in runs.items() if r is not None and r[1] - r[0] >= 2 * slipped.stride]
    assert slipped.whole.knot == "unknot" and len(sides) == 1, slipped.to_dict()
    run = slipped.bight(sides[0])
    apex = curve.landmarks["apex"] * (len(pts) - 1)
    assert run[0] <= apex <= run[1] + slipped.stride, (run, apex)
    for kind in ("overhand", "straight"):
        c = prebuilt_curve(kind).points
        other = slipped_ends(c[:: max(1, len(c) // 150)], projections=5, seed=1)
        assert all(
            r is None or r[1] - r[0] < 2 * other.stride for r in (other.bight("first"), other.bight("last"))
        ), (kind, other.to_dict())
