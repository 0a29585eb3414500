"""How the rope behaves as a cord: the measured set-ups of docs/rope.md, shared by tests and scripts.

Each check builds its own DIRECT pybullet client with the given `PhysicsSettings`, lays a rope of
the given `RopeParams` (a seed adds a small random perturbation of the laid curve, about a
millimetre, so that chaotic outcomes are sampled), steps it exactly as the world does
(`rope.before_step()` then one `stepSimulation()` per `time_step_s`) and returns a small report.

- `cantilever`: a straight end clamped level; droop and the tip's path (does a tip stand out, is
  it at rest).
- `tail_settle`: a 30 cm tail hanging from a clamp, its end pushed 3 cm sideways and let go.
- `free_fall`: a straight 40 cm rope dropped from rest (damping is not honey).
- `released_coil`: one turn of 3 cm radius with 20 cm straight ends laid on a table top and let go.
- `pinched_loop`: a crossed loop of 40 cm pinched at its crossing, hanging.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import pybullet as p

from .physics import PhysicsSettings, apply
from .rope import Rope, RopeParams, drag, polyline_length_m


def _client(physics: PhysicsSettings) -> int:
    cid = p.connect(p.DIRECT)
    apply(cid, physics)
    return cid


def _jitter(points: np.ndarray, seed: int, amplitude_m: float = 0.001) -> np.ndarray:
    """The curve with a smooth seeded perturbation (seed 0: as laid)."""
    if seed == 0:
        return points
    rng = np.random.default_rng(seed)
    s = np.linspace(0.0, 1.0, len(points))
    wave = np.zeros_like(points)
    for k in range(1, 4):
        wave += rng.normal(size=3) * np.sin(np.pi * k * s + rng.uniform(0, np.pi))[:, None] / k
    return points + amplitude_m * wave


def _steps(physics: PhysicsSettings, seconds: float) -> int:
    return int(round(seconds / physics.time_step_s))


def _step(rope: Rope) -> None:
    rope.before_step()
    p.stepSimulation(physicsClientId=rope.client_id)


def _clamp(rope: Rope, links: range) -> None:
    """Hold `links` in their current poses with fixed constraints to the world (as a vice)."""
    cid = rope.client_id
    for i in links:
        pos, orn = p.getBasePositionAndOrientation(rope.body_ids[i], physicsClientId=cid)
        c = p.createConstraint(
            rope.body_ids[i], -1, -1, -1, p.JOINT_FIXED, [0, 0, 0], [0, 0, 0], pos,
            childFrameOrientation=orn, physicsClientId=cid,
        )  # fmt: skip
        p.changeConstraint(c, maxForce=1000.0, physicsClientId=cid)


def _path_m(points: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum()) if len(points) > 1 else 0.0


def _sized(params: RopeParams, links: int) -> RopeParams:
    """`params` with `links` links of the same spacing (so the same physics per link)."""
    return replace(params, links=links, length_m=links * params.spacing_m)


# ------------------------------------------------------------------------------------- cantilever


@dataclass(frozen=True)
class CantileverReport:
    droop_m: float  # 1.0 m minus the free tip's height after `seconds`
    tip_path_m: float  # the tip's path over the last 0.5 s (sum of per-step displacements)
    max_bend_rad: float  # the largest joint bend away from straight at the end
    links: int
    line_before: np.ndarray  # centreline (links + 1, 3) as laid and after `seconds`, m
    line_after: np.ndarray


def cantilever(
    params: RopeParams | None = None,
    physics: PhysicsSettings | None = None,
    seed: int = 0,
    free_m: float = 0.10,
    clamp_links: int = 6,
    seconds: float = 2.0,
) -> CantileverReport:
    """A straight rope of `round(free_m / spacing) + clamp_links` links laid level at z = 1 m, its
    first `clamp_links` links held in their laid pose, gravity on, for `seconds`."""
    params, physics = params or RopeParams(), physics or PhysicsSettings()
    n = round(free_m / params.spacing_m) + clamp_links
    rp = _sized(params, n)
    x = np.linspace(0.0, rp.length_m + 0.02, 400)
    line = np.stack((x, np.zeros_like(x), np.ones_like(x)), axis=1)
    cid = _client(physics)
    try:
        rope = Rope(cid, rp, _jitter(line, seed))
        before = rope.centreline()
        _clamp(rope, range(clamp_links))
        steps = _steps(physics, seconds)
        last = _steps(physics, 0.5)
        tips = []
        for k in range(steps):
            _step(rope)
            if k >= steps - last - 1:
                tips.append(rope.centreline()[-1])
        axes = rope.link_axes()
        bend = np.arccos(np.clip(np.einsum("ij,ij->i", axes[:-1], axes[1:]), -1.0, 1.0))
        return CantileverReport(
            1.0 - float(tips[-1][2]), _path_m(np.array(tips)), float(bend.max()), n, before, rope.centreline()
        )
    finally:
        p.disconnect(cid)


# ------------------------------------------------------------------------------------ tail settle


@dataclass(frozen=True)
class TailSettleReport:
    spread_m: float  # the end's largest distance from its mean position over the window
    pushed_m: float  # how far sideways the push moved the end
    window_s: tuple[float, float]


def tail_settle(
    params: RopeParams | None = None,
    physics: PhysicsSettings | None = None,
    seed: int = 0,
    tail_m: float = 0.30,
    push_m: float = 0.03,
    window_s: tuple[float, float] = (1.5, 2.0),
    clamp_links: int = 2,
) -> TailSettleReport:
    """A `tail_m` tail hanging straight down from a clamp (its top `clamp_links` links held, as
    between a gripper's pads), left 0.5 s, its end pushed `push_m` sideways (a force-limited
    point-to-point pull over 0.3 s) and let go; the end's spread over `window_s` after release."""
    params, physics = params or RopeParams(), physics or PhysicsSettings()
    n = round(tail_m / params.spacing_m) + clamp_links
    rp = _sized(params, n)
    z = np.linspace(1.0, 1.0 - rp.length_m - 0.02, 400)
    line = np.stack((np.zeros_like(z), np.zeros_like(z), z), axis=1)
    cid = _client(physics)
    try:
        rope = Rope(cid, rp, _jitter(line, seed))
        _clamp(rope, range(clamp_links))
        for _ in range(_steps(physics, 0.5)):
            _step(rope)
        end0 = rope.centreline()[-1]
        # the rope's own one-link pull: the end grabbed at its tip, moved sideways, held, let go
        drag(cid, rope, -1, (0.0, 1.0, 0.0), 2.0, push_m / 0.3, 0.3, hold_s=0.2, step=lambda: _step(rope))
        pushed = float(np.linalg.norm(rope.centreline()[-1] - end0))
        ends = []
        for k in range(_steps(physics, window_s[1])):
            _step(rope)
            if (k + 1) * physics.time_step_s >= window_s[0]:
                ends.append(rope.centreline()[-1])
        pts = np.array(ends)
        spread = float(np.linalg.norm(pts - pts.mean(axis=0), axis=1).max())
        return TailSettleReport(spread, pushed, window_s)
    finally:
        p.disconnect(cid)


# --------------------------------------------------------------------------------------- free fall


@dataclass(frozen=True)
class FreeFallReport:
    fall_time_s: float  # time until the rope's mean height is 1 m below where it started (inf: never)
    free_fall_time_s: float  # the same for a body without any drag: sqrt(2 / g)


def free_fall(
    params: RopeParams | None = None,
    physics: PhysicsSettings | None = None,
    seed: int = 0,
    length_m: float = 0.40,
    drop_m: float = 1.0,
    max_s: float = 1.5,
) -> FreeFallReport:
    """A straight `length_m` rope laid level at rest 2 m up and let fall."""
    params, physics = params or RopeParams(), physics or PhysicsSettings()
    rp = _sized(params, round(length_m / params.spacing_m))
    x = np.linspace(0.0, rp.length_m + 0.02, 200)
    line = np.stack((x, np.zeros_like(x), np.full_like(x, 2.0)), axis=1)
    cid = _client(physics)
    try:
        rope = Rope(cid, rp, _jitter(line, seed))
        z0 = float(rope.link_positions()[:, 2].mean())
        fall = float("inf")
        for k in range(_steps(physics, max_s)):
            _step(rope)
            if z0 - float(rope.link_positions()[:, 2].mean()) >= drop_m:
                fall = (k + 1) * physics.time_step_s
                break
        g = abs(physics.gravity_m_s2[2])
        return FreeFallReport(fall, float(np.sqrt(2.0 * drop_m / g)) if g > 0 else float("inf"))
    finally:
        p.disconnect(cid)


# ---------------------------------------------------------------------------------- released coil


@dataclass(frozen=True)
class CoilReport:
    end_path_m: float  # the longer of the two ends' paths over `seconds` after release
    end_paths_m: tuple[float, float]


def coil_curve(radius_m: float, straight_m: float, lift_m: float, z_m: float) -> np.ndarray:
    """One flat turn of `radius_m` between two straight ends of `straight_m` along +x; the second
    half of the turn rises by `lift_m` so that its strand passes over the first at the crossing."""
    a = np.linspace(0.0, 2.0 * np.pi, 400)
    rise = lift_m * np.clip((a - np.pi) / (0.8 * np.pi), 0.0, 1.0)
    turn = np.stack((radius_m * np.sin(a), -radius_m * np.cos(a), z_m + rise), axis=1)
    lead = np.stack((np.linspace(-straight_m, 0.0, 100), np.full(100, -radius_m), np.full(100, z_m)), axis=1)
    out = np.stack(
        (np.linspace(0.0, straight_m + 0.05, 100), np.full(100, -radius_m), np.full(100, z_m + lift_m)),
        axis=1,
    )
    return np.vstack((lead, turn[1:], out[1:]))


def released_coil(
    params: RopeParams | None = None,
    physics: PhysicsSettings | None = None,
    seed: int = 0,
    radius_m: float = 0.03,
    straight_m: float = 0.20,
    seconds: float = 3.0,
) -> CoilReport:
    """A rope laid on a table top as one turn of `radius_m` with `straight_m` straight ends,
    released at rest; the ends' paths over `seconds`."""
    params, physics = params or RopeParams(), physics or PhysicsSettings()
    top = 0.75
    cid = _client(physics)
    try:
        table = p.createCollisionShape(p.GEOM_BOX, halfExtents=[0.5, 0.5, 0.02], physicsClientId=cid)
        p.createMultiBody(0, table, basePosition=[0, 0, top - 0.02], physicsClientId=cid)
        z = top + params.radius_m + 0.0005
        curve = coil_curve(radius_m, straight_m, params.diameter_m + 0.001, z)
        whole = 2 * straight_m + 2 * np.pi * radius_m
        rp = _sized(params, int(whole / params.spacing_m))
        assert polyline_length_m(curve) > rp.length_m
        rope = Rope(cid, rp, _jitter(curve, seed, 0.0005))
        a, b = [rope.centreline()[0]], [rope.centreline()[-1]]
        for _ in range(_steps(physics, seconds)):
            _step(rope)
            line = rope.centreline()
            a.append(line[0])
            b.append(line[-1])
        paths = (_path_m(np.array(a)), _path_m(np.array(b)))
        return CoilReport(max(paths), paths)
    finally:
        p.disconnect(cid)


# ----------------------------------------------------------------------------------- pinched loop


@dataclass(frozen=True)
class LoopReport:
    width_m: float  # widest horizontal extent of the loop's links (max pairwise horizontal distance)
    laid_width_m: float
    height_m: float  # the loop's vertical extent below the pinch
    line_before: np.ndarray  # centreline (links + 1, 3) as laid and after `seconds`, m
    line_after: np.ndarray


def pinched_loop_curve(loop_m: float, tail_m: float, gap_m: float, z_m: float) -> np.ndarray:
    """A crossed loop of `loop_m` (a teardrop) hanging in the xz plane below its crossing at
    (0, 0, z_m): the rope comes in from the upper left (y = -gap/2), runs down to the right,
    round the bottom and back up from the lower left to the crossing, and leaves to the upper right
    (y = +gap/2); the legs meet at the crossing at 90 degrees; `tail_m` tails."""
    r = loop_m / (2.0 + 1.5 * np.pi)  # two straight legs of r and a 270-degree arc
    c = np.array([0.0, z_m])
    o = c - np.array([0.0, r * np.sqrt(2.0)])
    down_right, up_right = np.array([1.0, -1.0]) / np.sqrt(2.0), np.array([1.0, 1.0]) / np.sqrt(2.0)
    t1 = c + r * down_right
    ang = np.linspace(np.pi / 4, np.pi / 4 - 1.5 * np.pi, 500)  # clockwise from the upper right
    arc = o + r * np.stack((np.cos(ang), np.sin(ang)), axis=1)
    t2 = arc[-1]
    leg1 = c + np.linspace(0.0, 1.0, 60)[:, None] * (t1 - c)
    leg2 = t2 + np.linspace(0.0, 1.0, 60)[:, None] * (c - t2)
    lead = c - np.linspace(tail_m, 0.0, 100)[:, None] * down_right
    out = c + np.linspace(0.0, tail_m + 0.05, 100)[:, None] * up_right
    xz = np.vstack((lead, leg1[1:], arc[1:], leg2[1:], out[1:]))
    s = np.concatenate(([0.0], np.cumsum(np.linalg.norm(np.diff(xz, axis=0), axis=1))))
    y = gap_m * (np.clip((s - tail_m) / loop_m, 0.0, 1.0) - 0.5)
    return np.stack((xz[:, 0], y, xz[:, 1]), axis=1)


def pinched_loop(
    params: RopeParams | None = None,
    physics: PhysicsSettings | None = None,
    seed: int = 0,
    loop_m: float = 0.40,
    tail_m: float = 0.10,
    seconds: float = 1.0,
) -> LoopReport:
    """A crossed loop of `loop_m` with `tail_m` tails, laid round in a vertical plane, the two
    links at its crossing held by fixed constraints to the world (a pinch), hanging `seconds`."""
    params, physics = params or RopeParams(), physics or PhysicsSettings()
    gap = params.diameter_m + 0.001
    curve = pinched_loop_curve(loop_m, tail_m, gap, 1.0)
    rp = _sized(params, int((loop_m + 2 * tail_m) / params.spacing_m))
    cid = _client(physics)
    try:
        rope = Rope(cid, rp, _jitter(curve, seed))
        centres = rope.link_positions()
        a = int(np.argmin(np.linalg.norm(centres[: rp.links // 2] - [0, -0.5 * gap, 1.0], axis=1)))
        half = rp.links // 2
        b = half + int(np.argmin(np.linalg.norm(centres[half:] - [0, 0.5 * gap, 1.0], axis=1)))
        _clamp(rope, range(max(a - 1, 0), a + 1))
        _clamp(rope, range(b, min(b + 2, rp.links)))
        inside = slice(a + 1, b)

        def extent() -> tuple[float, float]:
            pts = rope.link_positions()[inside]
            d = np.linalg.norm(pts[:, None, :2] - pts[None, :, :2], axis=2)
            return float(d.max()), float(1.0 - pts[:, 2].min())

        laid, _ = extent()
        before = rope.centreline()
        for _ in range(_steps(physics, seconds)):
            _step(rope)
        width, height = extent()
        return LoopReport(width, laid, height, before, rope.centreline())
    finally:
        p.disconnect(cid)
