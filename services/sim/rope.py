"""The rope: a chain of capsules joined by point-to-point constraints, stiff in bending like a cord.

One pybullet multibody per capsule (a single multibody with spherical joints, and pybullet's soft
bodies, were measured to fail for knots: see docs/rope.md). Neighbouring capsules are joined at their
end points by force-limited `JOINT_POINT2POINT` constraints and do not collide with each other; every
other pair collides. Each capsule's straight part is as long as the link spacing, so the rounded
ends overlap at the joints and no gap opens when the rope bends.

Bending (`RopeParams.bending`):
- "solver" (the default): a second constraint per joint, `JOINT_FIXED`, whose force cap
  (`bend_yield_nm`) makes it a rigid-plastic hinge solved by the constraint solver at every
  substep: below the cap the joint holds its rest bend (implicitly, so stiff and at rest instead of
  an explicit spring past its stability limit), above it the joint yields. Where a joint has been
  bent more than `bend_set_rad` past its rest, the rest follows (a plastic set: a turn laid or
  bent into the rope stays a turn, as a cord's set). The rest starts as the laid shape.
- "torque" (sessions 1-3, kept for comparison): a torque `k * (z_i x z_{i+1})` between neighbours,
  computed in numpy once per `stepSimulation()` call, limp and swinging (docs/rope.md).
Either way `Rope.before_step()`, called before every `stepSimulation()`, keeps the bending up to
date, and a joint whose links press on another strand of the same rope bends freely
(`bend_release_on_contact`: free loops stay stiff, a knot core can close on what passes through it).

Also here: `prebuilt_curve()` (centrelines for tests and the judge's controls), `tug()` (the
measured pull test: the rope's own links pulled apart by force-limited constraints), and the grip
protocol's pieces (`dress_slipped_overhand()`, `free_tail_links()`).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import pybullet as p

RGBA = tuple[float, float, float, float]

RED: RGBA = (0.85, 0.12, 0.10, 1.0)
BLUE: RGBA = (0.10, 0.25, 0.85, 1.0)
WHITE: RGBA = (0.92, 0.92, 0.90, 1.0)

BENDING_MODELS = ("solver", "torque")


@dataclass(frozen=True)
class RopeParams:
    """Every physical parameter of the rope (SI units, in the names).

    Defaults: the training rope (red first half, blue second half), with the values measured in
    docs/rope.md. `white()` gives the unseen white rope with the same physics.
    """

    length_m: float = 1.2
    diameter_m: float = 0.005
    # 60 links of 20 mm (4 diameters): with solver bending the chain's solver compliance grows
    # with its length; 60 links settle with 2 inner solver passes where 80 needed 4 (a clamped
    # end crept down to 8 cm with 2) at half the cost (docs/rope.md, "Cord behaviour").
    links: int = 60
    # 10 g links: the force per link mass must stay under ~1000 m/s^2 at a ~1 ms step, or a tugged
    # strand pulls through another (6 g links lost the overhand at 10 N in 1 of 3 seeds). The rope
    # is much heavier than a real 5 mm cord: 0.6 kg, 5.9 N.
    mass_per_link_kg: float = 0.01
    friction: float = 0.8  # rope on rope and on fingers (pybullet combines the two bodies' values)
    rolling_friction: float = 0.0
    spinning_friction: float = 0.0
    linear_damping: float = 0.04
    angular_damping: float = 0.04
    # How bending is computed: "solver" (rigid-plastic hinges in the constraint solver) or
    # "torque" (the explicit spring of sessions 1-3, which could not be made stiff: docs/rope.md).
    bending: str = "solver"
    # Solver bending: the largest moment (N m) a joint's bending constraint applies before it
    # yields. A 10 cm end clamped level loads its first joint with ~0.025-0.036 N m (20 / 15 mm
    # links): 0.05 holds it out (0.1-0.2 cm droop, the solver's own softness); 0.02 drooped 4 cm and
    # swung (15 mm links). The bending length (EI / weight)^(1/3) of a real 5 mm cord is 10-15 cm.
    bend_yield_nm: float = 0.05
    # Solver bending: a joint bent more than this past its rest takes a set (the rest follows, so
    # at most this much springs back when the load goes). Small, because the set is what damps the
    # chain's ringing: 0.1 rad left a pushed 30 cm tail swinging 1.7 cm at 2 s, 0.01 settles it to
    # 0.5 cm; below the solver's own compliance under load (0.002-0.005) a clamped end creeps down.
    bend_set_rad: float = 0.01
    # Solver bending: the rest starts as the laid shape (a laid coil stays: 0.8-2 cm of end travel
    # in 3 s, against 11 cm with a straight rest); False: straight.
    bend_rest_laid: bool = True
    # Torque bending only: per joint; EI = k * spacing = 4.8e-4 N m^2 (a 10 cm end droops 9.4 cm).
    bend_stiffness_nm_per_rad: float = 0.032
    # No bending resistance at a joint whose links press on another strand of the rope: free loops
    # stay stiff, a knot core can close on what passes through it (docs/rope.md, "Grip"). With
    # solver bending such a joint keeps the bend it has when the contact ends (it yielded at zero
    # moment), so a closed core stays closed.
    bend_release_on_contact: bool = True
    # Strength of the joints between neighbouring capsules (N): far above any tug, so the rope does
    # not stretch; finite, so a solver blow-up cannot fling links to infinity.
    joint_max_force_n: float = 500.0
    rgba_first_half: RGBA = RED
    rgba_second_half: RGBA = BLUE

    def __post_init__(self) -> None:
        if self.links < 3:
            raise ValueError(f"links must be >= 3, got {self.links}")
        for name in ("length_m", "diameter_m", "mass_per_link_kg", "joint_max_force_n"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        for name in (
            "friction",
            "rolling_friction",
            "spinning_friction",
            "linear_damping",
            "angular_damping",
            "bend_stiffness_nm_per_rad",
            "bend_yield_nm",
            "bend_set_rad",
        ):
            if getattr(self, name) < 0.0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.bending not in BENDING_MODELS:
            raise ValueError(f"bending must be one of {BENDING_MODELS}, got {self.bending!r}")
        for name in ("rgba_first_half", "rgba_second_half"):
            rgba = getattr(self, name)
            if len(rgba) != 4 or not all(0.0 <= c <= 1.0 for c in rgba):
                raise ValueError(f"{name} must be 4 values in [0, 1], got {rgba}")

    @property
    def spacing_m(self) -> float:
        """Distance between neighbouring joint points (m), the length of one link."""
        return self.length_m / self.links

    @property
    def radius_m(self) -> float:
        return 0.5 * self.diameter_m

    @classmethod
    def white(cls, **overrides: object) -> RopeParams:
        """The unseen white rope: both halves white, same physics unless overridden."""
        return cls(rgba_first_half=WHITE, rgba_second_half=WHITE, **overrides)  # type: ignore[arg-type]


# ----------------------------------------------------------------------------------------- geometry


def polyline_length_m(points: np.ndarray) -> float:
    """Length along a (n, 3) polyline (m)."""
    pts = np.asarray(points, dtype=float)
    return float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())


def resample_chain(polyline: np.ndarray, links: int, spacing_m: float) -> np.ndarray:
    """Walk along `polyline` and return (links + 1, 3) joint points exactly `spacing_m` apart.

    Each next joint point is where a sphere of radius `spacing_m` around the current one first
    meets the polyline further on, so every chord (one capsule) has exactly the link length and a
    curved polyline is followed as closely as straight links allow. Raises ValueError when the
    polyline ends before `links` chords fit (it must be at least `links * spacing_m` long).
    """
    pts = np.asarray(polyline, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 2:
        raise ValueError(f"polyline must be (n >= 2, 3), got {pts.shape}")
    out = [pts[0].copy()]
    seg, u0 = 0, 0.0  # the current point lies on segment `seg` at parameter u0
    current = pts[0].copy()
    r2 = spacing_m * spacing_m
    for _ in range(links):
        found = False
        while seg < len(pts) - 1:
            a, b = pts[seg], pts[seg + 1]
            d = b - a
            dd = float(d @ d)
            if dd > 0.0:
                # |a + u d - current|^2 = r^2, the larger root beyond u0
                f = a - current
                bq = 2.0 * float(f @ d)
                cq = float(f @ f) - r2
                disc = bq * bq - 4.0 * dd * cq
                if disc >= 0.0:
                    u = (-bq + np.sqrt(disc)) / (2.0 * dd)
                    if u0 - 1e-12 <= u <= 1.0 + 1e-9:  # round-off: an exact-length polyline fits
                        u = min(u, 1.0)
                        current = a + u * d
                        u0 = u
                        found = True
                        break
            seg += 1
            u0 = 0.0
        if not found:
            raise ValueError(
                f"polyline too short for {links} links of {spacing_m:.4f} m "
                f"(its length is {polyline_length_m(pts):.4f} m)"
            )
        out.append(current.copy())
    return np.array(out)


def _quat_z_to(direction: np.ndarray) -> tuple[float, float, float, float]:
    """Quaternion (x, y, z, w) that turns the local z axis onto the unit vector `direction`."""
    z = np.array([0.0, 0.0, 1.0])
    d = direction / np.linalg.norm(direction)
    c = float(z @ d)
    if c < -1.0 + 1e-9:  # opposite: half turn about x
        return (1.0, 0.0, 0.0, 0.0)
    axis = np.cross(z, d)
    w = np.sqrt(0.5 * (1.0 + c))
    xyz = axis / (2.0 * w)
    return (float(xyz[0]), float(xyz[1]), float(xyz[2]), float(w))


def _z_axes(quats: np.ndarray) -> np.ndarray:
    """Local z axes in world coordinates of (n, 4) quaternions (x, y, z, w) -> (n, 3)."""
    x, y, z, w = quats[:, 0], quats[:, 1], quats[:, 2], quats[:, 3]
    return np.stack(
        (2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y)),
        axis=1,
    )


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton products a * b of (n, 4) quaternions (x, y, z, w)."""
    ax, ay, az, aw = a[:, 0], a[:, 1], a[:, 2], a[:, 3]
    bx, by, bz, bw = b[:, 0], b[:, 1], b[:, 2], b[:, 3]
    return np.stack(
        (
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ),
        axis=1,
    )


def _quat_conj(q: np.ndarray) -> np.ndarray:
    return q * np.array([-1.0, -1.0, -1.0, 1.0])


def _quat_angle_rad(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rotation angle between (n, 4) unit quaternions a and b (rad, in [0, pi])."""
    dot = np.abs(np.einsum("ij,ij->i", a, b))
    return 2.0 * np.arccos(np.clip(dot, 0.0, 1.0))


def _quat_toward(a: np.ndarray, b: np.ndarray, fraction: np.ndarray) -> np.ndarray:
    """Slerp from a toward b by `fraction` (rows of (n, 4) unit quaternions, the short way)."""
    dot = np.einsum("ij,ij->i", a, b)
    b = np.where(dot[:, None] < 0.0, -b, b)
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    sin = np.sin(theta)
    small = sin < 1e-6
    wa = np.where(small, 1.0 - fraction, np.sin((1.0 - fraction) * theta) / np.where(small, 1.0, sin))
    wb = np.where(small, fraction, np.sin(fraction * theta) / np.where(small, 1.0, sin))
    out = wa[:, None] * a + wb[:, None] * b
    return out / np.linalg.norm(out, axis=1, keepdims=True)


# ---------------------------------------------------------------------------------------------- rope


class Rope:
    """A capsule-chain rope in one pybullet client.

    `centreline` is any (n, 3) polyline (m) at least `params.length_m` long, laid where the rope
    should start: a scenario can lay it around a box or over fingers. It is walked from its first
    point and cut into `params.links` straight links of `params.spacing_m` (see `resample_chain`),
    so a (links + 1, 3) array of joint points already spaced by the link length is used as it is.
    Link i spans joint points i and i + 1; the first half of the links (by index) gets
    `rgba_first_half`, the rest `rgba_second_half`.

    `body_ids[i]` is the pybullet body of link i (one base-only multibody per capsule);
    `constraint_ids[i]` joins link i to link i + 1.
    """

    def __init__(self, client_id: int, params: RopeParams, centreline: np.ndarray) -> None:
        self.client_id = client_id
        self.params = params
        self.spacing_m = params.spacing_m
        self._half_m = 0.5 * params.spacing_m
        joints = resample_chain(np.asarray(centreline, dtype=float), params.links, params.spacing_m)
        cid = client_id
        col = p.createCollisionShape(
            p.GEOM_CAPSULE, radius=params.radius_m, height=params.spacing_m, physicsClientId=cid
        )
        vis = [
            p.createVisualShape(
                p.GEOM_CAPSULE,
                radius=params.radius_m,
                length=params.spacing_m,
                rgbaColor=list(rgba),
                physicsClientId=cid,
            )
            for rgba in (params.rgba_first_half, params.rgba_second_half)
        ]
        self.body_ids: list[int] = []
        half = params.links // 2
        for i in range(params.links):
            a, b = joints[i], joints[i + 1]
            body = p.createMultiBody(
                baseMass=params.mass_per_link_kg,
                baseCollisionShapeIndex=col,
                baseVisualShapeIndex=vis[0] if i < half else vis[1],
                basePosition=(0.5 * (a + b)).tolist(),
                baseOrientation=_quat_z_to(b - a),
                physicsClientId=cid,
            )
            p.changeDynamics(
                body,
                -1,
                lateralFriction=params.friction,
                rollingFriction=params.rolling_friction,
                spinningFriction=params.spinning_friction,
                restitution=0.0,
                linearDamping=params.linear_damping,
                angularDamping=params.angular_damping,
                physicsClientId=cid,
            )
            self.body_ids.append(body)

        def neighbours(i: int, joint_type: int, max_force: float, child_orn: Sequence[float]) -> int:
            """A constraint from link i's end to link i + 1's start (frames as pybullet takes them)."""
            c = p.createConstraint(
                self.body_ids[i],
                -1,
                self.body_ids[i + 1],
                -1,
                joint_type,
                [0.0, 0.0, 0.0],
                [0.0, 0.0, self._half_m],
                [0.0, 0.0, -self._half_m],
                parentFrameOrientation=[0.0, 0.0, 0.0, 1.0],
                childFrameOrientation=list(child_orn),
                physicsClientId=cid,
            )
            p.changeConstraint(c, maxForce=max_force, physicsClientId=cid)
            return c

        self.constraint_ids: list[int] = []
        for i in range(params.links - 1):
            self.constraint_ids.append(
                neighbours(i, p.JOINT_POINT2POINT, params.joint_max_force_n, (0.0, 0.0, 0.0, 1.0))
            )
            # Neighbours overlap at their rounded ends by design: their contact would fight the joint.
            p.setCollisionFilterPair(self.body_ids[i], self.body_ids[i + 1], -1, -1, 0, physicsClientId=cid)
        # Solver bending: one capped JOINT_FIXED per joint. pybullet holds parent * parent_frame =
        # child * child_frame, so with an identity parent frame the child frame q_{i+1}^-1 q_i is
        # the joint's rest bend (the laid one, or straight). The cap binds the angular rows (N m)
        # and the linear ones (N, negligible beside the point-to-point joint's 500 N).
        self.bend_ids: list[int] = []
        self._rest = np.tile([0.0, 0.0, 0.0, 1.0], (max(params.links - 1, 0), 1))
        self._released = np.zeros(params.links - 1, dtype=bool)
        if params.bending == "solver":
            if params.bend_rest_laid:
                quat = self._quats()
                self._rest = _quat_mul(_quat_conj(quat[1:]), quat[:-1])
            self.bend_ids = [
                neighbours(i, p.JOINT_FIXED, params.bend_yield_nm, self._rest[i].tolist())
                for i in range(params.links - 1)
            ]
        self._ids_set = frozenset(self.body_ids)
        # body id -> link index (-1: not this rope), for vectorised contact look-ups
        self._link_of_body = np.full(max(self.body_ids) + 1, -1, dtype=np.int64)
        self._link_of_body[self.body_ids] = np.arange(params.links)

    # ------------------------------------------------------------------------------- state reads

    def _poses(self) -> tuple[np.ndarray, np.ndarray]:
        """Link centres (links, 3) and quaternions (links, 4) from pybullet."""
        cid = self.client_id
        states = [p.getBasePositionAndOrientation(b, physicsClientId=cid) for b in self.body_ids]
        pos = np.array([s[0] for s in states])
        quat = np.array([s[1] for s in states])
        return pos, quat

    def link_positions(self) -> np.ndarray:
        """Centres of the links (links, 3), m."""
        return self._poses()[0]

    def link_axes(self) -> np.ndarray:
        """Unit axes of the links (links, 3), pointing from joint i to joint i + 1."""
        return _z_axes(self._poses()[1])

    def _ends(self) -> tuple[np.ndarray, np.ndarray]:
        """Start and end points of every link's axis segment, (links, 3) each."""
        pos, quat = self._poses()
        z = _z_axes(quat) * self._half_m
        return pos - z, pos + z

    def centreline(self) -> np.ndarray:
        """Physical centreline (links + 1, 3), m: the rope's two free ends and, between them, the
        midpoint of each joint's two capsule end points (they coincide while the joint holds)."""
        starts, ends = self._ends()
        inner = 0.5 * (ends[:-1] + starts[1:])
        return np.vstack((starts[:1], inner, ends[-1:]))

    def max_joint_gap_m(self) -> float:
        """Integrity check: the largest distance between neighbouring capsules' joint points (m)."""
        starts, ends = self._ends()
        return float(np.linalg.norm(ends[:-1] - starts[1:], axis=1).max())

    def nearest_link(self, point: Sequence[float]) -> tuple[int, float]:
        """Index of the link whose axis segment is closest to `point`, and that distance (m)."""
        starts, ends = self._ends()
        d = ends - starts
        q = np.asarray(point, dtype=float)
        t = np.clip(np.einsum("ij,ij->i", q - starts, d) / (self.spacing_m**2), 0.0, 1.0)
        dist = np.linalg.norm(starts + t[:, None] * d - q, axis=1)
        i = int(np.argmin(dist))
        return i, float(dist[i])

    def self_contacts(self) -> list[tuple[int, int, float, float]]:
        """Contacts between rope links from the last step: (link a, link b, distance m, normal N).

        Distance < 0 is penetration. Costs one `getContactPoints()` over the whole world.
        """
        index = {b: i for i, b in enumerate(self.body_ids)}
        out = []
        for c in p.getContactPoints(physicsClientId=self.client_id):
            a, b = c[1], c[2]
            if a in index and b in index:
                out.append((index[a], index[b], float(c[8]), float(c[9])))
        return out

    # ------------------------------------------------------------------------------------ dynamics

    def touching_links(self) -> np.ndarray:
        """(links,) bool: links pressed on another rope strand (not a neighbour) in the last step.

        One `getContactPoints()` over the whole world; contacts with other bodies are ignored.
        """
        touch = np.zeros(self.params.links, dtype=bool)
        cps = p.getContactPoints(physicsClientId=self.client_id)
        if not cps:
            return touch
        arr = np.array([(c[1], c[2], c[9]) for c in cps])
        a = arr[:, 0].astype(np.int64)
        b = arr[:, 1].astype(np.int64)
        top = len(self._link_of_body) - 1
        la = np.where((a >= 0) & (a <= top), self._link_of_body[np.clip(a, 0, top)], -1)
        lb = np.where((b >= 0) & (b <= top), self._link_of_body[np.clip(b, 0, top)], -1)
        hit = (la >= 0) & (lb >= 0) & (arr[:, 2] > 0.0) & (np.abs(la - lb) > 1)
        touch[la[hit]] = True
        touch[lb[hit]] = True
        return touch

    def before_step(self) -> None:
        """Bring this step's bending up to date; call before every `stepSimulation()`.

        Solver bending: joints whose links press on another strand lose their cap (they bend
        freely) and take their current bend as rest when the contact ends; a joint bent more than
        `bend_set_rad` past its rest takes a set (the rest follows to within `bend_set_rad`).
        Torque bending: applies k * (z_i x z_{i+1}) on link i and the opposite on link i + 1
        (pybullet clears external torques after each call; within one call they act on every
        substep), none at joints pressed on another strand.
        """
        if self.params.bending == "solver":
            self._update_solver_bending()
        else:
            self._apply_bending_torques()

    def _quats(self) -> np.ndarray:
        cid = self.client_id
        return np.array([p.getBasePositionAndOrientation(b, physicsClientId=cid)[1] for b in self.body_ids])

    def bend_from_rest_rad(self) -> np.ndarray:
        """(links - 1,) angle (rad) by which each joint is bent away from its rest (solver bending;
        for torque bending the rest is straight)."""
        quat = self._quats()
        return _quat_angle_rad(_quat_mul(_quat_conj(quat[1:]), quat[:-1]), self._rest)

    def _update_solver_bending(self) -> None:
        prm, cid = self.params, self.client_id
        if not self.bend_ids:
            return
        quat = self._quats()
        rel = _quat_mul(_quat_conj(quat[1:]), quat[:-1])  # the child frame with no error now
        if prm.bend_release_on_contact:
            touch = self.touching_links()
            released = touch[:-1] | touch[1:]
        else:
            released = self._released
        freed = released & ~self._released
        gripped = self._released & ~released
        target = self._rest.copy()
        target[gripped] = rel[gripped]  # it yielded at zero moment: it keeps the bend it has
        dev = _quat_angle_rad(rel, self._rest)
        over = ~released & ~gripped & (dev > prm.bend_set_rad)
        if over.any():
            target[over] = _quat_toward(self._rest[over], rel[over], 1.0 - prm.bend_set_rad / dev[over])
        for j in np.flatnonzero(freed):
            p.changeConstraint(self.bend_ids[j], maxForce=0.0, physicsClientId=cid)
        for j in np.flatnonzero(gripped | over):
            p.changeConstraint(
                self.bend_ids[j],
                jointChildFrameOrientation=target[j].tolist(),
                maxForce=prm.bend_yield_nm,
                physicsClientId=cid,
            )
        self._rest = target
        self._released = released

    def _apply_bending_torques(self) -> None:
        k = self.params.bend_stiffness_nm_per_rad
        if k <= 0.0:
            return
        cid = self.client_id
        z = _z_axes(self._quats())
        tj = k * np.cross(z[:-1], z[1:])  # torque of joint j on link j (and minus on link j + 1)
        if self.params.bend_release_on_contact:
            touch = self.touching_links()
            tj[touch[:-1] | touch[1:]] = 0.0
        tau = np.zeros_like(z)
        tau[:-1] += tj
        tau[1:] -= tj
        world = p.WORLD_FRAME
        for b, t in zip(self.body_ids, tau.tolist(), strict=True):
            p.applyExternalTorque(b, -1, t, world, physicsClientId=cid)

    def set_collision_with(self, body_id: int, enabled: bool) -> None:
        """Turn collision between every rope link and every link of `body_id` on or off."""
        cid = self.client_id
        other_links = range(-1, p.getNumJoints(body_id, physicsClientId=cid))
        for b in self.body_ids:
            for link in other_links:
                p.setCollisionFilterPair(b, body_id, -1, link, int(enabled), physicsClientId=cid)

    def remove(self) -> None:
        """Remove the rope's constraints and bodies from the client."""
        cid = self.client_id
        for c in self.constraint_ids + self.bend_ids:
            p.removeConstraint(c, physicsClientId=cid)
        for b in self.body_ids:
            p.removeBody(b, physicsClientId=cid)
        self.constraint_ids = []
        self.bend_ids = []
        self.body_ids = []
        self._ids_set = frozenset()


# ----------------------------------------------------------------------------------- prebuilt curves

CURVE_KINDS = (
    "straight",
    "hanging",
    "draped",
    "loop",
    "overhand",
    "overhand-control",
    "slipped-overhand",
    "slipped-control",
)


@dataclass(frozen=True)
class PrebuiltCurve:
    """A dense centreline polyline (n, 3), m, and named places along it.

    `landmarks` maps a name ("apex": the bight's apex, "core": the knot's middle) to the fraction
    of the polyline's length from its first point, so that `round(f * links)` is the link there.
    """

    kind: str
    points: np.ndarray
    landmarks: dict[str, float] = field(default_factory=dict)

    def link_index(self, name: str, links: int) -> int:
        """The link nearest the landmark `name` on a rope of `links` links built on this curve."""
        return int(np.clip(round(self.landmarks[name] * links), 0, links - 1))


def _trefoil(t: np.ndarray, scale_m: float, z_ratio: float) -> np.ndarray:
    """The standard trefoil (sin t + 2 sin 2t, cos t - 2 cos 2t, -h sin 3t), scaled.

    Between t = pi and 3 pi it starts and ends at the tip of one lobe, (0, -3 s, 0), heading +x;
    its crossings lie at t = 3.918 / 6.554, 4.460 / 8.107 and 6.012 / 8.648, with heights
    differing by 1.452 * s * h.
    """
    return np.stack(
        (
            scale_m * (np.sin(t) + 2.0 * np.sin(2.0 * t)),
            scale_m * (np.cos(t) - 2.0 * np.cos(2.0 * t)),
            -scale_m * z_ratio * np.sin(3.0 * t),
        ),
        axis=1,
    )


def _line(a: np.ndarray, b: np.ndarray, step_m: float) -> np.ndarray:
    n = max(2, int(np.ceil(np.linalg.norm(b - a) / step_m)) + 1)
    return a + np.linspace(0.0, 1.0, n)[:, None] * (b - a)


def _join(*pieces: np.ndarray) -> np.ndarray:
    """Concatenate polylines, dropping a piece's first point where it repeats the last one."""
    out = [pieces[0]]
    for piece in pieces[1:]:
        if np.linalg.norm(piece[0] - out[-1][-1]) < 1e-9:
            piece = piece[1:]
        out.append(piece)
    return np.vstack(out)


def _smooth(points: np.ndarray, window_m: float) -> np.ndarray:
    """Moving average over about `window_m` of arc, ends pinned (rounds the corners of a sketch)."""
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    step = float(np.median(seg)) if len(seg) else 1.0
    half = max(1, int(round(0.5 * window_m / step)))
    padded = np.vstack((np.repeat(points[:1], half, 0), points, np.repeat(points[-1:], half, 0)))
    kernel = np.ones(2 * half + 1) / (2 * half + 1)
    out = np.stack([np.convolve(padded[:, k], kernel, mode="valid") for k in range(3)], axis=1)
    out[0], out[-1] = points[0], points[-1]
    return out


def _arc_fraction(points: np.ndarray, index: int) -> float:
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    return float(seg[:index].sum() / seg.sum())


def _inplane_normals(points: np.ndarray) -> np.ndarray:
    """Unit normals in the xy plane, the tangent turned +90 degrees about z, (n, 3)."""
    tan = np.gradient(points, axis=0)
    nrm = np.stack((-tan[:, 1], tan[:, 0], np.zeros(len(points))), axis=1)
    return nrm / np.linalg.norm(nrm, axis=1, keepdims=True)


def prebuilt_curve(
    kind: str,
    length_m: float = 1.2,
    scale_m: float = 0.014,
    z_ratio: float = 0.6,
    step_m: float = 0.001,
) -> PrebuiltCurve:
    """A centreline (dense polyline, m) for tests and for the judge's negative controls.

    Every curve lies around the origin, its knot (if any) in the xy plane, and is at least
    `length_m` long measured along it (the last tail runs a little longer, so that a `Rope` cut
    from the first point always fits). `scale_m` sets the knot's size (a trefoil's lobes reach
    3 * scale_m from its middle), `z_ratio` how far strands are apart at crossings (1.45 *
    scale_m * z_ratio); the defaults give 12 mm, over twice the 5 mm diameter: a loose knot.

    kinds:
    - "straight": along +x.
    - "hanging": a catenary in the xz plane whose ends are 1.0 m apart at z = 0 (for a 1.2 m rope;
      `length_m - 0.2` in general), as a rope held by both ends hangs: no jerk when it is held so.
    - "draped": hung over a horizontal bar along y at the origin (an inverted U): no knot.
    - "loop": a crossed loop, the end not passed through: no knot (determinant 1).
    - "overhand": an open trefoil, loose, ends leaving along -x and +x (determinant 3).
    - "overhand-control": the same, the end passed over the loop instead of through (1).
    - "slipped-overhand": the end's last pass through the loop made by a bight (the core of a bow):
      whole rope determinant 1, the part from the first end to the apex 3. Landmarks "apex" and
      "tuck" (where the bight's legs pass through the loop).
    - "slipped-control": the bight laid over the loop instead of through it (1 whole and cut).
    """
    if kind not in CURVE_KINDS:
        raise ValueError(f"unknown curve kind {kind!r}; known: {', '.join(CURVE_KINDS)}")
    extra_m = 0.15 * length_m  # spare tail: chords are shorter than arcs on curves
    if kind == "straight":
        pts = _line(np.array([-0.5 * length_m, 0, 0]), np.array([0.5 * length_m + extra_m, 0, 0]), step_m)
        return PrebuiltCurve(kind, pts, {"middle": 0.5 * length_m / (length_m + extra_m)})
    if kind == "hanging":
        half = 0.5 * (length_m - 0.2)
        lo, hi = 1e-3, 1e3  # catenary parameter a: 2 a sinh(half / a) = length_m, by bisection
        for _ in range(200):
            a = 0.5 * (lo + hi)
            lo, hi = (a, hi) if 2.0 * a * np.sinh(half / a) > length_m else (lo, a)
        x = np.linspace(-half, half, 4001)
        pts = np.stack((x, np.zeros_like(x), a * (np.cosh(x / a) - np.cosh(half / a))), axis=1)
        tangent = pts[-1] - pts[-2]
        tail = _line(pts[-1], pts[-1] + tangent / np.linalg.norm(tangent) * extra_m, step_m)
        return PrebuiltCurve(kind, _join(pts, tail), {"middle": 0.5 * length_m / (length_m + extra_m)})
    if kind == "draped":
        radius = 0.01
        leg = 0.5 * (length_m - np.pi * radius)
        ang = np.linspace(np.pi, 0.0, 64)
        top = np.stack((radius * np.cos(ang), np.zeros_like(ang), radius * np.sin(ang)), axis=1)
        pts = _join(
            _line(np.array([-radius, 0, -leg]), top[0], step_m),
            top,
            _line(top[-1], np.array([radius, 0, -leg - extra_m]), step_m),
        )
        return PrebuiltCurve(kind, pts, {"top": 0.5 * length_m / polyline_length_m(pts)})

    t = np.linspace(np.pi, 3.0 * np.pi, 2000)
    core = _trefoil(t, scale_m, z_ratio)
    zt = 1.0 * scale_m * z_ratio  # tail heights where they cross below the first lobe's tip
    # The trefoil starts and ends at the same point: part its two ends in height (A below, B
    # above) over the first ~0.3 rad, well before the first crossings (0.78 rad from either end).
    core[:, 2] += zt * (
        np.exp(-0.5 * ((3.0 * np.pi - t) / 0.3) ** 2) - np.exp(-0.5 * ((t - np.pi) / 0.3) ** 2)
    )
    if kind in ("overhand", "overhand-control", "loop"):
        if kind == "overhand-control":
            # Lift the end's last pass (crossing at t = 8.648, normally under) over the loop.
            bump = np.exp(-0.5 * ((t - 8.648) / 0.25) ** 2)
            core[:, 2] += 2.6 * scale_m * z_ratio * bump
        if kind == "loop":
            # Stop before the end's pass through the loop and lead the end out of the loop's side.
            keep = t <= 7.33
            core = core[keep]
            out = core[-1] + np.array([0.8660, 0.5, 0.0]) * (0.6 * length_m + extra_m)
            body = _join(core, _line(core[-1], out, step_m))
            body = _smooth(body, 0.01)
            n_body = polyline_length_m(body)
            a_start = core[0] + np.array([-(length_m + extra_m - n_body), 0, -zt])
            pts = _join(_line(a_start, core[0], step_m), body)
            return PrebuiltCurve(kind, pts, {"core": _arc_fraction(pts, len(pts) - len(body))})
        a0, b0 = core[0], core[-1]
        # Tails: A leaves backwards (-x) dipping below, B forwards (+x) rising above; they cross
        # once under the first lobe's tip, outside the knot (a twist of the closure, no knot).
        core_len = polyline_length_m(core)
        tail = 0.5 * (length_m - core_len)
        a_far = a0 + np.array([-tail, 0.0, -zt])
        b_far = b0 + np.array([tail + extra_m, 0.0, zt])
        pts = _join(
            _line(a_far, a0 + np.array([-0.03, 0, -zt]), step_m),
            _line(a0 + np.array([-0.03, 0, -zt]), a0, step_m),
            core,
            _line(b0, b0 + np.array([0.03, 0, zt]), step_m),
            _line(b0 + np.array([0.03, 0, zt]), b_far, step_m),
        )
        pts = _smooth(pts, 0.02)
        mid = _arc_fraction(pts, int(np.argmin(np.linalg.norm(pts - core.mean(0), axis=1))))
        return PrebuiltCurve(kind, pts, {"core": mid})

    # Slipped overhand: the rope from A runs the trefoil to lobe 3's tip (t = 7.33), then on as
    # leg 1 of a bight through the end's two tuck crossings (t = 8.107 over, 8.648 under) and past
    # the first lobe's tip; the apex turns back, leg 2 runs beside leg 1 at the same heights (so it
    # passes through the loop the same way) and leaves lobe 3's tip outwards as the free end B.
    t3 = 7.33
    i3 = int(np.searchsorted(t, t3))
    lead = core[: i3 + 1]
    leg_core = core[i3:]
    apex_run = 0.05  # leg 1 goes on past the first lobe's tip along +x before turning
    b0 = leg_core[-1]
    leg1 = _join(
        leg_core,
        _line(b0, b0 + np.array([0.03, 0, zt]), step_m),
        _line(b0 + np.array([0.03, 0, zt]), b0 + np.array([apex_run, 0, zt]), step_m),
    )
    leg1 = _smooth(leg1, 0.01)
    nrm = _inplane_normals(leg1)
    radial = leg1[0, :2] / np.linalg.norm(leg1[0, :2])
    if float(nrm[0, :2] @ radial) < 0.0:
        nrm = -nrm  # leg 2 on the outside of lobe 3, where B leaves
    s = np.concatenate(([0.0], np.cumsum(np.linalg.norm(np.diff(leg1, axis=0), axis=1))))
    gap_core = 1.7 * 0.005  # legs side by side, 8.5 mm centre to centre (5 mm rope)
    gap_apex = 0.035  # wide enough for 20-24 mm links to turn
    flare = np.clip((s - (s[-1] - 0.06)) / 0.06, 0.0, 1.0)
    gap = gap_core + (gap_apex - gap_core) * (3 * flare**2 - 2 * flare**3)
    leg2 = leg1 + gap[:, None] * nrm
    if kind == "slipped-control":
        # Both legs lifted over the loop at the tuck crossings: the bight lies on the loop.
        tt = np.interp(s, s[: len(leg_core)], t[i3:], right=t[-1])
        bump = np.exp(-0.5 * ((tt - 8.648) / 0.25) ** 2)
        lift = 2.6 * scale_m * z_ratio * bump
        leg1 = leg1 + lift[:, None] * np.array([0, 0, 1.0])
        leg2 = leg2 + lift[:, None] * np.array([0, 0, 1.0])
    centre = 0.5 * (leg1[-1] + leg2[-1])
    r_apex = 0.5 * float(np.linalg.norm(leg2[-1] - leg1[-1]))
    u = (leg1[-1] - centre) / r_apex
    fwd = np.array([1.0, 0.0, 0.0])
    ang = np.linspace(0.0, np.pi, 40)
    apex = centre + r_apex * (np.cos(ang)[:, None] * u + np.sin(ang)[:, None] * fwd)
    b_out = leg2[0, :2] / np.linalg.norm(leg2[0, :2])
    b_far = leg2[0] + np.array([b_out[0], b_out[1], 0.0]) * (0.08 + extra_m)
    body = _join(leg1, apex[1:-1], leg2[::-1], _line(leg2[0], b_far, step_m))
    body = _smooth(body, 0.006)
    n_lead = polyline_length_m(lead)
    # Whatever the knot does not use goes to A's tail, which leaves the first lobe backwards.
    a_tail = max(length_m - n_lead - polyline_length_m(body) + extra_m, 0.05)
    a0 = lead[0]
    pts = _join(
        _line(a0 + np.array([-a_tail, 0, -zt]), a0 + np.array([-0.03, 0, -zt]), step_m),
        _smooth(_join(_line(a0 + np.array([-0.03, 0, -zt]), a0, step_m), lead), 0.01),
        body,
    )
    apex_i = len(pts) - len(body) + len(leg1) + len(apex) // 2
    tuck_i = len(pts) - len(body) + int(np.searchsorted(s, s[len(leg_core) // 2]))
    return PrebuiltCurve(kind, pts, {"apex": _arc_fraction(pts, apex_i), "tuck": _arc_fraction(pts, tuck_i)})


# ---------------------------------------------------------------------------------------------- tug


@dataclass(frozen=True)
class TugReport:
    """What a tug did to the rope (SI units).

    `max_penetration_m` is the deepest contact between two rope links seen on the sampled steps (a
    strand passing through another shows as nearly a whole diameter); `max_joint_gap_m` the worst
    joint gap over the same steps; `end_distance_m` the final distance between the two pulled
    points; `slack_m` the rope between them (by index) minus that distance: rope taken up by a
    knot. `wall_s` is the wall time the tug took.
    """

    steps: int
    sim_time_s: float
    wall_s: float
    max_penetration_m: float
    max_joint_gap_m: float
    end_distance_m: float
    slack_m: float
    pulled_links: tuple[int, int]


def _pull_point_local(rope: Rope, link: int) -> list[float]:
    """Where a pull grabs `link`, in its frame: the rope's free end for an end link, else its centre."""
    if link == 0:
        return [0.0, 0.0, -rope._half_m]
    if link == rope.params.links - 1:
        return [0.0, 0.0, rope._half_m]
    return [0.0, 0.0, 0.0]


def _grab(rope: Rope, link: int, force_n: float) -> tuple[int, np.ndarray]:
    """A force-limited point-to-point constraint from `link`'s grab point to where it is now."""
    cid = rope.client_id
    local = _pull_point_local(rope, link)
    pos, orn = p.getBasePositionAndOrientation(rope.body_ids[link], physicsClientId=cid)
    world = np.array(p.multiplyTransforms(pos, orn, local, [0, 0, 0, 1])[0])
    c = p.createConstraint(
        rope.body_ids[link],
        -1,
        -1,
        -1,
        p.JOINT_POINT2POINT,
        [0, 0, 0],
        local,
        world.tolist(),
        physicsClientId=cid,
    )
    p.changeConstraint(c, world.tolist(), maxForce=force_n, physicsClientId=cid)
    return c, world


def _default_step(rope: Rope) -> Callable[[], None]:
    def step() -> None:
        rope.before_step()
        p.stepSimulation(physicsClientId=rope.client_id)

    return step


def _engine_step_s(client_id: int) -> float:
    return float(p.getPhysicsEngineParameters(physicsClientId=client_id)["fixedTimeStep"])


def tug(
    client_id: int,
    rope: Rope,
    force_n: float,
    speed_m_s: float,
    duration_s: float,
    hold_s: float = 1.0,
    time_step_s: float | None = None,
    links: tuple[int, int] = (0, -1),
    direction: Sequence[float] | None = None,
    step: Callable[[], None] | None = None,
    sample_every: int = 4,
    release: bool = True,
    anchor_first: bool = False,
    anchor_force_n: float = 200.0,
) -> TugReport:
    """Pull two rope links apart with force-limited point-to-point constraints and step the physics.

    Each of `links` (default: the two end links, grabbed at the rope's free ends; an inner link is
    grabbed at its centre; negative indices count from the end) is tied to a world point by a
    `JOINT_POINT2POINT` constraint limited to `force_n` (N); the two points move apart along
    `direction` (default: from the first link's grab point to the second's) at `speed_m_s` each
    for `duration_s`, then stay put for `hold_s`. With `anchor_first`, the first link is instead
    held where it is (limit `anchor_force_n`) and only the second moves: a standing end tied off.
    Mind the rope's weight: two grabs limited to less than half of it cannot hold it up.

    `step` advances the world by one `stepSimulation()` (default: `rope.before_step()` then
    `stepSimulation()`; a world with a robot passes its own). `time_step_s` is one call's time step
    (default: read from the engine). Contacts and joint gaps are sampled every `sample_every` steps
    (one `getContactPoints()` each). With `release`, the constraints are removed afterwards;
    otherwise they stay and the rope stays held. Returns a TugReport.
    """
    cid = client_id
    dt = _engine_step_s(cid) if time_step_s is None else time_step_s
    step = step or _default_step(rope)
    n = rope.params.links
    ia, ib = (int(i) % n for i in links)
    grabs = [_grab(rope, ia, anchor_force_n if anchor_first else force_n), _grab(rope, ib, force_n)]
    u = grabs[1][1] - grabs[0][1] if direction is None else np.asarray(direction, dtype=float)
    u = u / max(float(np.linalg.norm(u)), 1e-12)
    moves = (np.zeros(3) if anchor_first else -u, u)
    limits = (anchor_force_n if anchor_first else force_n, force_n)
    pull_steps = int(round(duration_s / dt))
    hold_steps = int(round(hold_s / dt))
    ids = rope._ids_set
    max_pen, max_gap = 0.0, 0.0
    t0 = time.perf_counter()
    for k in range(pull_steps + hold_steps):
        if k < pull_steps:
            d = speed_m_s * dt * (k + 1)
            for (c, start), m, f in zip(grabs, moves, limits, strict=True):
                p.changeConstraint(c, (start + d * m).tolist(), maxForce=f, physicsClientId=cid)
        step()
        if k % sample_every == 0:
            for cp in p.getContactPoints(physicsClientId=cid):
                if cp[1] in ids and cp[2] in ids and -cp[8] > max_pen:
                    max_pen = -cp[8]
            max_gap = max(max_gap, rope.max_joint_gap_m())
    wall = time.perf_counter() - t0
    line = rope.centreline()
    centres = rope.link_positions()
    pa = line[0] if ia == 0 else centres[ia]
    pb = line[-1] if ib == n - 1 else centres[ib]
    along = rope.spacing_m * (abs(ib - ia) + (0.5 if ia == 0 else 0.0) + (0.5 if ib == n - 1 else 0.0))
    dist = float(np.linalg.norm(pb - pa))
    if release:
        for c, _ in grabs:
            p.removeConstraint(c, physicsClientId=cid)
    total = pull_steps + hold_steps
    return TugReport(
        steps=total,
        sim_time_s=total * dt,
        wall_s=wall,
        max_penetration_m=max_pen,
        max_joint_gap_m=max_gap,
        end_distance_m=dist,
        slack_m=along - dist,
        pulled_links=(ia, ib),
    )


def drag(
    client_id: int,
    rope: Rope,
    link: int,
    direction: Sequence[float],
    force_n: float,
    speed_m_s: float,
    duration_s: float,
    hold_s: float = 0.0,
    time_step_s: float | None = None,
    step: Callable[[], None] | None = None,
) -> None:
    """Pull one link (grabbed as in `tug`) along `direction` at `speed_m_s` for `duration_s`,
    limited to `force_n` (N), keep it there for `hold_s`, then let go; steps the physics."""
    cid = client_id
    dt = _engine_step_s(cid) if time_step_s is None else time_step_s
    step = step or _default_step(rope)
    link = int(link) % rope.params.links
    c, start = _grab(rope, link, force_n)
    u = np.asarray(direction, dtype=float)
    u = u / max(float(np.linalg.norm(u)), 1e-12)
    moves = int(round(duration_s / dt))
    for k in range(moves + int(round(hold_s / dt))):
        target = start + u * speed_m_s * dt * min(k + 1, moves)
        p.changeConstraint(c, target.tolist(), maxForce=force_n, physicsClientId=cid)
        step()
    p.removeConstraint(c, physicsClientId=cid)


def dress_slipped_overhand(client_id: int, rope: Rope, apex: int, force_n: float = 10.0) -> None:
    """Tighten a slipped overhand as one dresses a bow: the standing end (link 0) held, the bight's
    apex (link `apex`) pulled away from it at 0.2 m/s for 0.5 s (limited to `force_n`), held
    0.5 s, let go. The free end is left free."""
    tug(
        client_id, rope, force_n, 0.2, 0.5, hold_s=0.5, links=(0, apex), anchor_first=True, sample_every=10**9
    )


def free_tail_links(rope: Rope) -> int:
    """How many links at the rope's last end lie beyond its last contact with another strand: the
    free tail's length outside a knot, in links (all links when no strand touches another). A
    bight sliding out of a knot core draws this tail in. Reads the contacts of the last step."""
    touching = np.flatnonzero(rope.touching_links())
    return int(rope.params.links - 1 - touching.max()) if len(touching) else rope.params.links


def hold(client_id: int, rope: Rope, link: int, force_n: float = 200.0) -> int:
    """Tie `link` (grabbed as in `tug`) to where it is now; returns the constraint id to remove."""
    return _grab(rope, int(link) % rope.params.links, force_n)[0]
