"""Knot topology of a rope's centreline: Alexander polynomial, determinant, linking number, slip knots.

The knot judge reads only the rope's centreline, an (N, 3) polyline. An open rope is first closed far
away (:func:`close_curve`), the closed polygon is projected onto random planes, and each projection's
knot diagram gives the Alexander polynomial exactly (integer arithmetic, no floating point after the
crossings are found). The determinant is ``|Δ(-1)|``: 1 for the unknot, 3 for the trefoil (overhand),
5 for the figure-eight. See docs/topology.md for the method, the criteria and the references.

``python -m knotlab.topology CURVE.npy`` prints one JSON report of an ``.npy`` curve.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections import Counter
from dataclasses import asdict, dataclass

import numpy as np

__all__ = [
    "CLOSURES",
    "KnotReport",
    "SlipReport",
    "TopologyError",
    "analyse",
    "bight_apex",
    "close_curve",
    "linking_number",
    "main",
    "slip_knot_test",
]

CLOSURES = ("sphere", "tangent", "random")
"""Ways to close an open curve: radially from its centroid, along its end tangents, or (analyse only)
both ends to a random far point drawn afresh for every projection."""

_FAR_FACTOR = 10.0  # closure sphere radius / curve radius: far enough to stand in for infinity
_ARC_STEP_RAD = math.radians(10.0)  # chords on the closure sphere sag by under 0.4 % of its radius
_TANGENT_SEGMENTS = 3  # end tangent = chord over the last few segments: steadier than the last link
_TRIES_PER_PROJECTION = 20  # random planes drawn for one projection before calling the curve degenerate
_REL_TOL = 1e-9  # distances under this fraction of the curve's size count as touching
_MIN_SIN = 1e-7  # crossings flatter than this (sine of the angle) are checked as overlapping segments
_KNOT_NAMES = {(1,): "unknot", (1, -1, 1): "trefoil", (1, -3, 1): "figure-eight"}
_PRIME_LIMIT = 2**25  # residues below 2**25: sums of 8192 products of two still fit in int64
_MAX_PRIMES = 64  # about 1600 bits of coefficient: far beyond any rope
_MAX_MATRIX = 8192  # int64 sums of this many products of two residues do not overflow


class TopologyError(ValueError):
    """A curve that cannot be analysed: wrong shape or dtype, non-finite, too short, or self-touching."""


@dataclass(frozen=True)
class KnotReport:
    """Knot type of one closed curve, by majority over random projections."""

    determinant: int  # |Δ(-1)|, majority over projections
    alexander: tuple[int, ...]  # normalised Alexander polynomial, lowest degree first; (1,) unknot-like
    knot: str  # "unknot", "trefoil", "figure-eight" or "other", named from the polynomial
    crossings: int  # crossings of the projection whose polynomial is reported (before simplification)
    projections: int  # projections that were analysed
    agreement: float  # fraction of projections that gave the majority determinant

    def to_dict(self) -> dict:
        """Plain JSON-ready dict (the polynomial as a list)."""
        out = asdict(self)
        out["alexander"] = list(self.alexander)
        return out


@dataclass(frozen=True)
class SlipReport:
    """Slip-knot test: the whole rope unknotted but the piece from one end to the bight's apex knotted."""

    whole: KnotReport  # the whole open rope, closed far away
    cut: KnotReport  # the piece from cut_end to apex_index (the knotted one if either is)
    apex_index: int  # index of the bight's apex in the input points
    cut_end: int  # 0 or N-1: the end the reported piece starts from
    is_slip: bool  # whole.knot == "unknot" and cut.knot != "unknot"

    def to_dict(self) -> dict:
        """Plain JSON-ready dict with both reports nested."""
        return {
            "whole": self.whole.to_dict(),
            "cut": self.cut.to_dict(),
            "apex_index": self.apex_index,
            "cut_end": self.cut_end,
            "is_slip": self.is_slip,
        }


# ---------------------------------------------------------------------------------------------------
# Input checks and closure


def _as_curve(points: np.ndarray, name: str = "points") -> np.ndarray:
    """(N>=4, 3) finite float array as float64, or TopologyError saying what is wrong."""
    try:
        arr = np.asarray(points)
    except (ValueError, TypeError) as exc:  # ragged nested lists
        raise TopologyError(f"{name} is not an array: {exc}") from None
    if arr.dtype.kind != "f":
        raise TopologyError(f"{name} must be a float array, got dtype {arr.dtype}")
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise TopologyError(f"{name} must have shape (N, 3), got {arr.shape}")
    if arr.shape[0] < 4:
        raise TopologyError(f"{name} needs at least 4 points, got {arr.shape[0]}")
    if not np.all(np.isfinite(arr)):
        raise TopologyError(f"{name} contains NaN or infinite values")
    return arr.astype(np.float64)


def _drop_repeats(pts: np.ndarray, closed: bool, name: str = "points") -> np.ndarray:
    """Remove repeated consecutive points (zero-length segments make every projection degenerate)."""
    scale = float(np.ptp(pts, axis=0).max())
    if scale == 0.0:
        raise TopologyError(f"{name}: all points coincide")
    step = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    pts = pts[np.concatenate([[True], step > _REL_TOL * scale])]
    if closed and len(pts) > 1 and np.linalg.norm(pts[-1] - pts[0]) <= _REL_TOL * scale:
        pts = pts[:-1]  # a closed curve given with its first point repeated at the end
    if len(pts) < (3 if closed else 2):
        raise TopologyError(f"{name}: too few distinct points ({len(pts)})")
    return pts


def _centre_radius(pts: np.ndarray) -> tuple[np.ndarray, float]:
    """Length-weighted centroid (independent of how densely the rope is sampled) and max distance to it."""
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    mids = 0.5 * (pts[1:] + pts[:-1])
    centre = (seg[:, None] * mids).sum(0) / seg.sum()
    return centre, float(np.linalg.norm(pts - centre, axis=1).max())


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def _ray_to_sphere(start: np.ndarray, direction: np.ndarray, centre: np.ndarray, radius: float) -> np.ndarray:
    """Point where the ray start + s*direction (s > 0, start inside) leaves the sphere."""
    f = start - centre
    b = float(f @ direction)
    s = -b + math.sqrt(b * b - (float(f @ f) - radius * radius))
    return start + s * direction


def _great_arc(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Unit vectors strictly between u and v along a great circle, at most _ARC_STEP_RAD apart."""
    angle = math.acos(float(np.clip(u @ v, -1.0, 1.0)))
    steps = math.ceil(angle / _ARC_STEP_RAD)
    if steps < 2:
        return np.empty((0, 3))
    w = v - (u @ v) * u
    if np.linalg.norm(w) < 1e-9:  # antipodal ends: any great circle through both will do
        w = np.cross(u, np.eye(3)[int(np.argmin(np.abs(u)))])
    w = _unit(w)
    a = np.linspace(0.0, angle, steps + 1)[1:-1, None]
    return np.cos(a) * u + np.sin(a) * w


def _end_tangents(pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Outward directions at the start and the end of an open polyline."""
    k = min(_TANGENT_SEGMENTS, len(pts) - 1)
    return _unit(pts[0] - pts[k]), _unit(pts[-1] - pts[-1 - k])


def close_curve(points: np.ndarray, method: str = "sphere") -> np.ndarray:
    """Close an open (N, 3) curve far away from it.

    Each end is extended by a straight ray to a sphere ten times the curve's radius (centred on its
    length-weighted centroid) and the two exit points are joined along a great circle of that sphere,
    which stands in for "joined at infinity". ``method`` picks the rays' directions: ``"sphere"``
    points them radially away from the centroid, ``"tangent"`` along the ends' own tangents (chord over
    the last three segments), which is steadier when an end lies near the tangle.

    Returns an (M, 3) closed polygon that starts with the input points (repeated consecutive points
    dropped); its last vertex joins its first (the first point is not repeated).
    """
    pts = _drop_repeats(_as_curve(points), closed=False)
    if method not in ("sphere", "tangent"):
        raise TopologyError(f"close_curve method must be 'sphere' or 'tangent', got {method!r}")
    centre, rho = _centre_radius(pts)
    tan_a, tan_b = _end_tangents(pts)
    if method == "sphere":
        # an end sitting on the centroid has no radial direction: fall back to its tangent
        da, db = pts[0] - centre, pts[-1] - centre
        tan_a = _unit(da) if np.linalg.norm(da) > _REL_TOL * rho else tan_a
        tan_b = _unit(db) if np.linalg.norm(db) > _REL_TOL * rho else tan_b
    radius = _FAR_FACTOR * rho
    far_a = _ray_to_sphere(pts[0], tan_a, centre, radius)
    far_b = _ray_to_sphere(pts[-1], tan_b, centre, radius)
    arc = centre + radius * _great_arc(_unit(far_b - centre), _unit(far_a - centre))
    return np.vstack([pts, far_b, arc, far_a])


def _close_at_point(pts: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """Join both ends of an open curve to one far point (the closure of Millett et al.)."""
    centre, rho = _centre_radius(pts)
    return np.vstack([pts, centre + _FAR_FACTOR * rho * direction])


# ---------------------------------------------------------------------------------------------------
# Projections and crossings


def _rotation(rng: np.random.Generator) -> np.ndarray:
    """Uniformly random rotation matrix (QR of a Gaussian matrix with the signs fixed)."""
    q, r = np.linalg.qr(rng.standard_normal((3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q


@dataclass(frozen=True)
class _Crossings:
    """Crossings between segments a[ia] and b[ib] of a projection on xy, viewed from +z."""

    ia: np.ndarray  # segment index on the first set
    ta: np.ndarray  # parameter along it, in (0, 1)
    ib: np.ndarray
    tb: np.ndarray
    a_over: np.ndarray  # True where the first set's strand is on top
    sign: np.ndarray  # +1 right-handed, -1 left-handed


def _crossings(
    a0: np.ndarray, a1: np.ndarray, b0: np.ndarray, b1: np.ndarray, pairs: np.ndarray, tol: float
) -> _Crossings | None:
    """All crossings between segments a0->a1 and b0->b1 (pairs masks which to test), in projection on xy.

    Vectorised: a bounding-box test over all pairs, then exact tests on the few that pass. Returns None
    when the projection is not regular: a crossing at (or within tol of) a vertex, overlapping
    near-parallel segments, or strands touching in depth.
    """
    lo_a, hi_a = np.minimum(a0, a1) - tol, np.maximum(a0, a1) + tol
    lo_b, hi_b = np.minimum(b0, b1), np.maximum(b0, b1)
    boxes = (
        pairs
        & (lo_a[:, None, 0] <= hi_b[None, :, 0])
        & (lo_b[None, :, 0] <= hi_a[:, None, 0])
        & (lo_a[:, None, 1] <= hi_b[None, :, 1])
        & (lo_b[None, :, 1] <= hi_a[:, None, 1])
    )
    ia, ib = np.nonzero(boxes)
    ra, rb = (a1 - a0)[ia], (b1 - b0)[ib]
    d = b0[ib] - a0[ia]
    den = ra[:, 0] * rb[:, 1] - ra[:, 1] * rb[:, 0]
    len_a = np.maximum(np.hypot(ra[:, 0], ra[:, 1]), tol)
    len_b = np.maximum(np.hypot(rb[:, 0], rb[:, 1]), tol)
    flat = np.abs(den) < _MIN_SIN * len_a * len_b
    if flat.any() and _flat_pairs_touch(d[flat], ra[flat], rb[flat], len_a[flat], tol):
        return None
    keep = ~flat
    ia, ib, ra, rb, d, den, len_a, len_b = (x[keep] for x in (ia, ib, ra, rb, d, den, len_a, len_b))
    t = (d[:, 0] * rb[:, 1] - d[:, 1] * rb[:, 0]) / den
    u = (d[:, 0] * ra[:, 1] - d[:, 1] * ra[:, 0]) / den
    eps_t, eps_u = tol / len_a, tol / len_b
    near = (t > -eps_t) & (t < 1 + eps_t) & (u > -eps_u) & (u < 1 + eps_u)
    at_vertex = (np.abs(t) < eps_t) | (np.abs(1 - t) < eps_t) | (np.abs(u) < eps_u) | (np.abs(1 - u) < eps_u)
    if (near & at_vertex).any():
        return None
    ia, ib, t, u, ra, rb, den = (x[near] for x in (ia, ib, t, u, ra, rb, den))
    za = a0[ia, 2] + t * ra[:, 2]
    zb = b0[ib, 2] + u * rb[:, 2]
    if (np.abs(za - zb) < tol).any():  # the strands touch: no projection can tell over from under
        return None
    a_over = za > zb
    sign = np.where(a_over, 1, -1) * np.sign(den).astype(int)
    return _Crossings(ia, t, ib, u, a_over, sign)


def _flat_pairs_touch(d: np.ndarray, ra: np.ndarray, rb: np.ndarray, len_a: np.ndarray, tol: float) -> bool:
    """Whether any nearly parallel segment pair comes within tol of overlapping in projection.

    d: start of b minus start of a; ra, rb: the segments; all in projection (only x, y are used).
    """
    p0, p1 = d[:, :2], d[:, :2] + rb[:, :2]
    r = ra[:, :2]
    off0 = (r[:, 0] * p0[:, 1] - r[:, 1] * p0[:, 0]) / len_a
    off1 = (r[:, 0] * p1[:, 1] - r[:, 1] * p1[:, 0]) / len_a
    apart = (np.minimum(np.abs(off0), np.abs(off1)) > tol) & (np.sign(off0) == np.sign(off1))
    s0 = (p0 * r).sum(1) / len_a**2
    s1 = (p1 * r).sum(1) / len_a**2
    eps = tol / len_a
    overlap = (np.maximum(s0, s1) > -eps) & (np.minimum(s0, s1) < 1 + eps)
    return bool((~apart & overlap).any())


def _diagram(poly: np.ndarray, tol: float) -> tuple[list[tuple[int, bool]], list[int]] | None:
    """Gauss code of a closed polygon projected on xy: passages (crossing id, over?) in order, and signs."""
    m = len(poly)
    nxt = np.roll(poly, -1, axis=0)
    i, j = np.indices((m, m))
    pairs = (j >= i + 2) & ~((i == 0) & (j == m - 1))  # each pair once, neighbours share a vertex
    found = _crossings(poly, nxt, poly, nxt, pairs, tol)
    if found is None:
        return None
    n = len(found.ia)
    pos = np.concatenate([found.ia + found.ta, found.ib + found.tb])
    cid = np.concatenate([np.arange(n), np.arange(n)])
    over = np.concatenate([found.a_over, ~found.a_over])
    order = np.argsort(pos, kind="stable")
    if n and np.diff(pos[order]).min() <= 1e-12:  # a triple point: two crossings at one place
        return None
    code = [(int(c), bool(o)) for c, o in zip(cid[order], over[order], strict=True)]
    return code, [int(s) for s in found.sign]


def _simplify(code: list[tuple[int, bool]]) -> list[tuple[int, bool]]:
    """Remove Reidemeister I kinks and II bigons from a Gauss code; the knot type does not change.

    R1: a crossing whose two passages are consecutive. R2: two crossings passed consecutively both over
    and, elsewhere, consecutively both under (if the bigon is not empty the pair is a connected-sum
    band, and removing it still keeps the knot type).
    """
    code = list(code)
    changed = True
    while changed and code:
        changed = False
        length = len(code)
        where = {p: k for k, p in enumerate(code)}
        for k in range(length):
            (c1, o1), (c2, o2) = code[k], code[(k + 1) % length]
            if c1 == c2:
                drop = {c1}
            elif o1 == o2:
                k1, k2 = where[(c1, not o1)], where[(c2, not o2)]
                if (k1 - k2) % length not in (1, length - 1):
                    continue
                drop = {c1, c2}
            else:
                continue
            code = [p for p in code if p[0] not in drop]
            changed = True
            break
    return code


# ---------------------------------------------------------------------------------------------------
# Exact Alexander polynomial


def _alexander_matrix(code: list[tuple[int, bool]], signs: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """Alexander matrix M(t) = A0 + t*A1 (crossings x arcs) of a Gauss code, from the Wirtinger relations.

    Arcs run from one undercrossing to the next. A crossing with over arc k, under arcs i (in) and
    j (out) gives the row (1-t) at k, t at i and -1 at j; a crossing of the other sign swaps t and -1.
    """
    ids = sorted({c for c, _ in code})
    renum = {c: r for r, c in enumerate(ids)}
    n = len(ids)
    over_arc, in_arc, out_arc = [0] * n, [0] * n, [0] * n
    arc = 0
    for c, is_over in code:
        r = renum[c]
        if is_over:
            over_arc[r] = arc % n  # after the last undercrossing the walk is back on arc 0
        else:
            in_arc[r] = arc
            arc += 1
            out_arc[r] = arc % n
    a0 = np.zeros((n, n), dtype=np.int64)
    a1 = np.zeros((n, n), dtype=np.int64)
    for c in ids:
        r = renum[c]
        a0[r, over_arc[r]] += 1
        a1[r, over_arc[r]] -= 1
        if signs[c] > 0:
            a1[r, in_arc[r]] += 1
            a0[r, out_arc[r]] -= 1
        else:
            a0[r, in_arc[r]] -= 1
            a1[r, out_arc[r]] += 1
    return a0, a1


def _is_prime(n: int) -> bool:
    if n < 2 or n % 2 == 0:
        return n == 2
    return all(n % d for d in range(3, math.isqrt(n) + 1, 2))


_PRIMES: list[int] = []


def _prime(index: int) -> int:
    """The index-th largest prime below _PRIME_LIMIT (found by trial division once, then cached)."""
    n = _PRIMES[-1] - 1 if _PRIMES else _PRIME_LIMIT - 1
    while len(_PRIMES) <= index:
        if _is_prime(n):
            _PRIMES.append(n)
        n -= 1
    return _PRIMES[index]


def _solve_mod(b: np.ndarray, rhs: np.ndarray, p: int) -> tuple[int, np.ndarray] | None:
    """(det B, B^-1 rhs) modulo p by Gauss-Jordan elimination, or None if B is singular mod p."""
    m = b.shape[0]
    aug = np.concatenate([b, rhs], axis=1) % p
    det = 1
    for c in range(m):
        nz = np.flatnonzero(aug[c:, c])
        if nz.size == 0:
            return None
        r = c + int(nz[0])
        if r != c:
            aug[[c, r]] = aug[[r, c]]
            det = -det
        pivot = int(aug[c, c])
        det = det * pivot % p
        aug[c] = aug[c] * pow(pivot, -1, p) % p
        factor = aug[:, c].copy()
        factor[c] = 0
        aug -= factor[:, None] * aug[c][None, :] % p
        aug %= p
    return det % p, aug[:, m:]


def _charpoly_mod(h: np.ndarray, p: int) -> np.ndarray:
    """Coefficients (lowest degree first) of det(xI - H) modulo p.

    Reduces H to upper Hessenberg form by similarity transforms, then uses the Hessenberg recurrence
    p_k = (x - h_kk) p_(k-1) - sum_i h_ik (h_(i+1,i) ... h_(k,k-1)) p_(i-1); both steps are O(m^3).
    """
    h = h.copy()
    m = h.shape[0]
    for j in range(m - 2):
        nz = np.flatnonzero(h[j + 1 :, j])
        if nz.size == 0:
            continue
        r = j + 1 + int(nz[0])
        if r != j + 1:
            h[[j + 1, r]] = h[[r, j + 1]]
            h[:, [j + 1, r]] = h[:, [r, j + 1]]
        u = h[j + 2 :, j] * pow(int(h[j + 1, j]), -1, p) % p
        if u.any():
            h[j + 2 :] = (h[j + 2 :] - u[:, None] * h[j + 1][None, :] % p) % p
            h[:, j + 1] = (h[:, j + 1] + h[:, j + 2 :] @ u) % p
    polys = np.zeros((m + 1, m + 1), dtype=np.int64)
    polys[0, 0] = 1
    run = np.zeros(0, dtype=np.int64)  # run[i-1] = h_(i+1,i) ... h_(k,k-1) for the step k below
    for k in range(1, m + 1):
        prev = polys[k - 1]
        new = (np.roll(prev, 1) - h[k - 1, k - 1] * prev) % p
        if k >= 2:
            run = np.append(run, 1) * h[k - 1, k - 2] % p
            weights = h[: k - 1, k - 1] * run % p
            new = (new - weights @ polys[: k - 1] % p) % p
        polys[k] = new
    return polys[m]


def _det_poly_mod(a0: np.ndarray, a1: np.ndarray, p: int) -> np.ndarray:
    """Coefficients (lowest degree first) of det(A0 + t*A1) modulo p, m+1 of them.

    With B = A0 + c*A1 invertible, det(A0 + t*A1) = det(B) * det(I + (t-c) N) with N = B^-1 A1, and
    det(I + sN) = sum_k e_k(N) s^k comes from the characteristic polynomial of N; then s = t - c.
    """
    m = a0.shape[0]
    for c in (2, 3, 5, 7, 11, 13, -2, -3, 17, 19):  # B is singular where Δ(c) = 0 (the stevedore at 2)
        solved = _solve_mod(a0 + c * a1, a1, p)
        if solved is not None:
            break
    else:
        raise ArithmeticError("no invertible shift of the Alexander matrix")  # Δ with ten integer roots
    det_b, n = solved
    chi = _charpoly_mod(n, p)
    signs = np.where(np.arange(m + 1) % 2 == 0, 1, p - 1)
    q = chi[::-1] * signs % p * det_b % p  # q_k = det(B) e_k(N) = det(B) (-1)^k chi_(m-k)
    out = np.zeros(m + 1, dtype=np.int64)
    for k in range(m, -1, -1):  # Horner in t: out = out * (t - c) + q_k
        out = (np.roll(out, 1) - c * out) % p
        out[0] = (out[0] + q[k]) % p
    return out


def _det_poly(a0: np.ndarray, a1: np.ndarray) -> list[int]:
    """Exact integer coefficients (lowest degree first) of det(A0 + t*A1) for integer matrices.

    Computed modulo primes and combined by the Chinese remainder theorem. Primes are added until the
    modulus exceeds twice the Hadamard bound on the coefficients (proof; two primes for up to about 30
    crossings), or until one more prime leaves every coefficient unchanged (large diagrams; a wrong
    answer would also have to pass the Alexander polynomial checks in _normalise).
    """
    m = a0.shape[0]
    if m == 0:
        return [1]
    if m >= _MAX_MATRIX:
        raise TopologyError(f"knot diagram too large: {m + 1} crossings after simplification")
    # |coefficient| <= max over |t| = 1 of |det| <= product of the rows' Euclidean norms (Hadamard)
    log2_bound = 0.5 * float(np.log2(np.maximum(((np.abs(a0) + np.abs(a1)) ** 2).sum(1), 1)).sum())
    modulus, coeffs = 1, [0] * (m + 1)
    for index in range(_MAX_PRIMES):
        p = _prime(index)
        residues = _det_poly_mod(a0, a1, p)
        lift = modulus * pow(modulus, -1, p)  # CRT: keep the old residues, fix the new one
        new_modulus = modulus * p
        combined = [(c + (int(r) - c) * lift) % new_modulus for c, r in zip(coeffs, residues, strict=True)]
        old = [c - modulus if c > modulus // 2 else c for c in coeffs]
        coeffs, modulus = combined, new_modulus
        lifted = [c - modulus if c > modulus // 2 else c for c in coeffs]
        if math.log2(modulus) > log2_bound + 2 or (index >= 2 and lifted == old):
            return lifted
    raise ArithmeticError(f"Alexander polynomial coefficients did not settle in {_MAX_PRIMES} primes")


def _normalise(coeffs: list[int]) -> tuple[int, ...] | None:
    """Divide by ±t^k: lowest term t^0 with a positive constant. None if the result is no Alexander
    polynomial (zero, not palindromic, or Δ(1) != ±1), which flags a diagram read wrongly."""
    nz = [k for k, c in enumerate(coeffs) if c]
    if not nz:
        return None
    poly = coeffs[nz[0] : nz[-1] + 1]
    if poly[0] < 0:
        poly = [-c for c in poly]
    if poly != poly[::-1] or abs(sum(poly)) != 1:
        return None
    return tuple(poly)


def _projection_polynomial(
    poly: np.ndarray, rot: np.ndarray, tol: float
) -> tuple[tuple[int, ...], int] | None:
    """(Alexander polynomial, crossings) of a closed polygon seen through one rotation, None if degenerate."""
    found = _diagram(poly @ rot.T, tol)
    if found is None:
        return None
    code, signs = found
    crossings = len(signs)
    reduced = _simplify(code)
    if not reduced:
        return (1,), crossings
    a0, a1 = _alexander_matrix(reduced, signs)
    alexander = _normalise(_det_poly(a0[:-1, :-1], a1[:-1, :-1]))
    return None if alexander is None else (alexander, crossings)


def _determinant(alexander: tuple[int, ...]) -> int:
    return abs(sum(c if k % 2 == 0 else -c for k, c in enumerate(alexander)))


def _knot_name(alexander: tuple[int, ...]) -> str:
    return _KNOT_NAMES.get(alexander, "other")


# ---------------------------------------------------------------------------------------------------
# Public API


def analyse(
    points: np.ndarray, closed: bool = False, projections: int = 9, seed: int = 0, closure: str = "sphere"
) -> KnotReport:
    """Knot type of a rope centreline.

    points: (N>=4, 3) float array. closed: the curve's last point joins its first (a repeated first
    point is fine); otherwise the open curve is closed far away by ``closure`` (see :func:`close_curve`;
    ``"random"`` joins both ends to a random far point, redrawn for every projection, so the projections
    vote over closures as in Millett et al.). projections: random planes to vote over; seed seeds them.

    Returns a KnotReport: the majority determinant over the projections (ties go to the one seen with
    fewer crossings) and the most common Alexander polynomial among the projections that gave it. Raises
    TopologyError for bad input or a curve that touches itself (no regular projection found).
    """
    pts = _as_curve(points)
    if projections < 1:
        raise TopologyError(f"projections must be at least 1, got {projections}")
    if closure not in CLOSURES:
        raise TopologyError(f"closure must be one of {CLOSURES}, got {closure!r}")
    rng = np.random.default_rng(seed)
    if closed:
        poly = _drop_repeats(pts, closed=True)
    elif closure == "random":
        open_pts = _drop_repeats(pts, closed=False)
    else:
        poly = close_curve(pts, closure)
    results: list[tuple[tuple[int, ...], int]] = []
    for _ in range(projections):
        for _try in range(_TRIES_PER_PROJECTION):
            if not closed and closure == "random":
                poly = _close_at_point(open_pts, _unit(rng.standard_normal(3)))
            tol = _REL_TOL * float(np.ptp(poly, axis=0).max())
            got = _projection_polynomial(poly, _rotation(rng), tol)
            if got is not None:
                results.append(got)
                break
        else:
            raise TopologyError(
                f"no regular projection in {_TRIES_PER_PROJECTION} tries: the curve touches or passes through itself"
            )
    return _majority(results)


def _majority(results: list[tuple[tuple[int, ...], int]]) -> KnotReport:
    """Majority determinant (ties: the one seen with fewer crossings), then its most common polynomial."""
    dets = Counter(_determinant(a) for a, _ in results)
    fewest = {d: min(c for a, c in results if _determinant(a) == d) for d in dets}
    det = max(dets, key=lambda d: (dets[d], -fewest[d]))
    ours = [(a, c) for a, c in results if _determinant(a) == det]
    polys = Counter(a for a, _ in ours)
    alexander = max(polys, key=lambda a: (polys[a], -min(c for b, c in ours if b == a)))
    crossings = min(c for a, c in ours if a == alexander)
    return KnotReport(
        determinant=det,
        alexander=alexander,
        knot=_knot_name(alexander),
        crossings=crossings,
        projections=len(results),
        agreement=dets[det] / len(results),
    )


def linking_number(loop_a: np.ndarray, loop_b: np.ndarray, seed: int = 0) -> int:
    """Linking number of two closed polylines ((N>=4, 3) float arrays, last point joins the first).

    Counted exactly from one regular random projection: the sum of the signs of the crossings where
    loop_a passes over loop_b (checked against the crossings where loop_b passes over). Its sign follows
    the loops' orientations and agrees with the Gauss linking integral. Raises TopologyError for bad input
    or loops that touch.
    """
    a = _drop_repeats(_as_curve(loop_a, "loop_a"), closed=True, name="loop_a")
    b = _drop_repeats(_as_curve(loop_b, "loop_b"), closed=True, name="loop_b")
    rng = np.random.default_rng(seed)
    tol = _REL_TOL * float(np.ptp(np.vstack([a, b]), axis=0).max())
    pairs = np.ones((len(a), len(b)), dtype=bool)
    for _ in range(_TRIES_PER_PROJECTION):
        rot = _rotation(rng)
        qa, qb = a @ rot.T, b @ rot.T
        found = _crossings(qa, np.roll(qa, -1, axis=0), qb, np.roll(qb, -1, axis=0), pairs, tol)
        if found is None:
            continue
        a_on_top = int(found.sign[found.a_over].sum())
        if a_on_top == int(found.sign[~found.a_over].sum()):
            return a_on_top
    raise TopologyError(f"no regular projection in {_TRIES_PER_PROJECTION} tries: the loops touch")


def _subdivided(pts: np.ndarray, at_least: int = 4) -> np.ndarray:
    """Insert segment midpoints until there are enough points (the curve itself does not change)."""
    while len(pts) < at_least:
        mids = 0.5 * (pts[1:] + pts[:-1])
        out = np.empty((2 * len(pts) - 1, 3))
        out[0::2], out[1::2] = pts, mids
        pts = out
    return pts


@dataclass(frozen=True)
class SlippedEnds:
    """Where an open rope whose whole is unknotted is slipped from each end (session 11).

    ``from_first``: the cut points ``b`` at which the piece from the first end to ``b`` is knotted;
    ``from_last``: those at which the piece from ``b`` to the last end is. A slipped overhand is
    knotted on one side of its bight only; a bow (both ends slipped: two bights, each pulled
    through the other's turn) on both sides, each over its own bight's rope. Empty when the whole
    rope is knotted (then it is no slip knot at all)."""

    whole: KnotReport
    from_first: tuple[int, ...]
    from_last: tuple[int, ...]
    stride: int

    def bight(self, end: str) -> tuple[int, int] | None:
        """The longest run of consecutive cut points (``stride`` apart) slipped from ``end``
        ("first" or "last"): the bight's rope, (first index, last index), or None."""
        cuts = self.from_first if end == "first" else self.from_last
        best: tuple[int, int] | None = None
        start = prev = None
        for b in (*cuts, None):
            if b is not None and prev is not None and b - prev <= self.stride:
                prev = b
                continue
            if start is not None and (best is None or prev - start > best[1] - best[0]):
                best = (start, prev)
            start = prev = b
        return best

    def to_dict(self) -> dict[str, object]:
        return {
            "whole": self.whole.to_dict(),
            "bight_from_first": self.bight("first"),
            "bight_from_last": self.bight("last"),
        }


def slipped_ends(
    points: np.ndarray, stride: int = 2, projections: int = 5, seed: int = 0, closure: str = "sphere"
) -> SlippedEnds:
    """Cut an open centreline at every ``stride``-th interior point and read both pieces (see
    :class:`SlippedEnds`); about 0.6 s for 150 points."""
    pts = _as_curve(points)
    whole = analyse(pts, projections=projections, seed=seed, closure=closure)
    first: list[int] = []
    last: list[int] = []
    if whole.knot == "unknot":
        for b in range(2, len(pts) - 2, stride):
            piece = analyse(_subdivided(pts[: b + 1]), projections=projections, seed=seed, closure=closure)
            if piece.knot != "unknot":
                first.append(b)
            piece = analyse(_subdivided(pts[b:][::-1]), projections=projections, seed=seed, closure=closure)
            if piece.knot != "unknot":
                last.append(b)
    return SlippedEnds(whole, tuple(first), tuple(last), stride)


def bight_apex(points: np.ndarray) -> int:
    """Index of the point farthest from the straight line through the two ends (never an end itself)."""
    pts = _as_curve(points)
    axis = pts[-1] - pts[0]
    rel = pts - pts[0]
    if np.linalg.norm(axis) > 0:
        dist = np.linalg.norm(np.cross(rel, _unit(axis)), axis=1)
    else:  # ends meet: farthest from them
        dist = np.linalg.norm(rel, axis=1)
    return 1 + int(np.argmax(dist[1:-1]))


def slip_knot_test(
    points: np.ndarray,
    apex_index: int | None = None,
    projections: int = 9,
    seed: int = 0,
    closure: str = "sphere",
) -> SlipReport:
    """Test an open rope centreline for a slip knot (a slipped overhand: the core of a bow).

    points: open (N>=4, 3) float array. The whole rope, closed far away, must be unknotted while the
    piece from one end (both are tried) to the bight's apex, closed far away, is knotted. apex_index
    defaults to :func:`bight_apex` (the point farthest from the line between the ends).

    Returns a SlipReport; ``cut`` is the knotted piece's report if either piece is knotted, else the
    piece from the first end.
    """
    pts = _as_curve(points)
    apex = bight_apex(pts) if apex_index is None else int(apex_index)
    if not 0 < apex < len(pts) - 1:
        raise TopologyError(f"apex_index must be an interior point, 1..{len(pts) - 2}, got {apex_index}")
    whole = analyse(pts, projections=projections, seed=seed, closure=closure)
    cuts = []
    for end, piece in ((0, pts[: apex + 1]), (len(pts) - 1, pts[apex:][::-1])):
        cuts.append((end, analyse(_subdivided(piece), projections=projections, seed=seed, closure=closure)))
        if cuts[-1][1].knot != "unknot":
            break
    cut_end, cut = cuts[-1] if cuts[-1][1].knot != "unknot" else cuts[0]
    return SlipReport(
        whole=whole,
        cut=cut,
        apex_index=apex,
        cut_end=cut_end,
        is_slip=whole.knot == "unknot" and cut.knot != "unknot",
    )


@dataclass(frozen=True)
class RobustReport:
    """A knot reading that does not rest on where the open ends happen to lie.

    ``readings`` maps ``"<closure>/trim<k>"`` to the knot read with that closure after ``k`` points
    were cut off each end; ``knot`` is their common name, or None when they disagree.
    """

    knot: str | None
    readings: dict[str, str]

    @property
    def robust(self) -> bool:
        return self.knot is not None

    def to_dict(self) -> dict[str, object]:
        return {"knot": self.knot, "readings": dict(self.readings)}


def robust_knot(points: np.ndarray, trim: int = 3, projections: int = 9, seed: int = 0) -> RobustReport:
    """The knot of an open centreline read under every closure, whole and with ``trim`` points cut
    off each end; it counts only when all six readings agree.

    Why: an open end lying beside another strand makes the closures disagree, and even agreeing ones
    can rest on the tip alone (measured: a rope whose end lay across a bight draped over the table
    edge read trefoil whole with two closures and unknot once one point was cut off; docs/judge.md).
    A real knot lies away from the tips and reads the same either way. A curve that touches itself
    in every projection reads ``unreadable``.
    """
    pts = _as_curve(points)
    if len(pts) - 2 * trim < 4:
        raise TopologyError(f"a curve of {len(pts)} points is too short to trim {trim} from each end")
    readings: dict[str, str] = {}
    for k in (0, trim) if trim > 0 else (0,):
        piece = pts[k : len(pts) - k]
        for closure in CLOSURES:
            try:
                readings[f"{closure}/trim{k}"] = analyse(
                    piece, projections=projections, seed=seed, closure=closure
                ).knot
            except TopologyError:
                readings[f"{closure}/trim{k}"] = "unreadable"
    names = set(readings.values())
    return RobustReport(names.pop() if len(names) == 1 and "unreadable" not in names else None, readings)


# ---------------------------------------------------------------------------------------------------
# Command line


def _one_line(exc: Exception) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


def main(argv: list[str] | None = None) -> int:
    """``python -m knotlab.topology CURVE.npy``: one JSON KnotReport on stdout; bad input exits 2."""
    parser = argparse.ArgumentParser(
        prog="python -m knotlab.topology",
        description="Knot type of a rope centreline stored as an (N, 3) float .npy array. Prints one JSON "
        "object: determinant, alexander (coefficients, lowest degree first), knot, crossings, "
        "projections, agreement.",
    )
    parser.add_argument("curve", help="path of an .npy file holding an (N>=4, 3) float array")
    parser.add_argument(
        "--closed", action="store_true", help="the curve is closed (last point joins the first)"
    )
    parser.add_argument(
        "--projections", type=int, default=9, help="random projections to vote over (default 9)"
    )
    parser.add_argument(
        "--closure",
        choices=CLOSURES,
        default="sphere",
        help="how an open curve is closed far away (default sphere)",
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of the random projections (default 0)")
    args = parser.parse_args(argv)
    try:
        points = np.load(args.curve, allow_pickle=False)
    except (OSError, ValueError, EOFError) as exc:
        print(f"knotlab.topology: error: cannot load {args.curve}: {_one_line(exc)}", file=sys.stderr)
        return 2
    try:
        report = analyse(
            points, closed=args.closed, projections=args.projections, seed=args.seed, closure=args.closure
        )
    except TopologyError as exc:
        print(f"knotlab.topology: error: {args.curve}: {_one_line(exc)}", file=sys.stderr)
        return 2
    print(json.dumps(report.to_dict()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
