"""Scenarios: the scene's fixed geometry, what a seed varies, and the paper's initial rope state.

Initial state (paper, section III-A): the rope twisted symmetrically and hung on the fingers of
both hands. Here the rope's middle runs under the box on the table, each side rises to one hand and
is wound once round both fingers of that gripper (fingers pointing forward and steeply up, side by
side). The overhand patterns set where the turn lies on the LEFT gripper's fingers: 1 across them
near the finger base, 2 diagonally from the base, 3 across them near the fingertips.

The overhand starts with the ropes crossed (docs/motions.md, "Session 5"): the right hand holds the
rope between its pads (no turn) and its tail is laid over to the left hand and down the left
fingers' gap, its end short of the left turn, as a person hands the robot the rope; the left tail
hangs from the left turn. The left turn is
wound so that the move of the motions (the turn slid off the fingertips over that end) ties an
overhand knot: wound the other way the same move leaves the rope unknotted (measured on the laid
geometry, docs/motions.md). The bowknot has one initial state, the crossed bights (session 11):
both hands wound, each tail laid over to the other hand as a bight along its finger gap, the two
arches crossing; the camera tells it from the overhand's (paper, experiment 1).

The ranges of :class:`Randomisation` are fixed here, before any policy is tuned, and written in
docs/world.md; they are never narrowed to make a number.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, replace

import numpy as np

from knotlab import robot as rb
from knotlab.messages import TrialSpec

from .rope import BLUE, RED, WHITE, RopeParams, polyline_length_m, resample_chain
from .sensors import Lighting


@dataclass(frozen=True)
class SceneGeometry:
    """Table, box and where the rope is laid (m, kg)."""

    table_top_z_m: float = rb.NOMINAL_TABLE_TOP_Z_M
    table_centre_xy_m: tuple[float, float] = (0.55, 0.0)
    table_half_extents_m: tuple[float, float, float] = (0.30, 0.45, 0.02)
    box_half_extents_m: tuple[float, float, float] = (0.05, 0.04, 0.05)
    box_centre_xy_m: tuple[float, float] = (rb.WORK_POSE.left_tcp_m[0], 0.0)
    box_tunnel_height_m: float = 0.012  # the gap under the box the rope's middle runs through
    box_foot_depth_m: float = 0.012
    box_mass_kg: float = 2.0
    box_friction: float = 0.9
    # grippers nearly closed at the start, the rope wound once round both fingers of each hand
    # (the Ian knot's loops): a full turn grips by friction (capstan), a rope merely laid over the
    # fingers slid off them within 3 s in 11 of 12 seeds (session 1's limp rope). 5 mm, the rope's
    # diameter: the overhand's handed-over end rests between the left pads (at 7 mm it slid 14 mm
    # down the gap into the turn while the state settled, 4 of 4 seeds)
    initial_opening_m: float = 0.005
    wrap_turns: float = 1.0
    wrap_advance_m: float = 0.006  # along the fingers per turn: the turn lies beside itself
    # the overhand's left turn in pattern 1 (across the fingers at their base): a helix with this pitch.
    # Laid with 6 mm (the rope's diameter and 1 mm), the settle inverted the helix on about 1
    # development seed in 9 (its two ends slipped past each other at the palm face) and the
    # knotting move then leaves an unknot (the turn's other handedness; docs/motions.md, "Session 8")
    hook_advance_m: float = 0.010
    # pattern 3's turn (near the fingertips) with 10 mm still settled inverted on 4 of 60
    # development seeds (20100-20159: 20104, 20106, 20129, 20143 read no trefoil after the
    # withdrawal); laid with 14 mm, none of the 60 did (docs/motions.md, "Session 10")
    hook_tip_advance_m: float = 0.014
    hook_diagonal_advance_m: float = 0.014  # pattern 2: the turn runs diagonally across the fingers
    # fingers point forward and this much upward at the start, like hooks: at 75 deg the wrists are
    # well clear of the table and a turn stays on the fingers (session 4's leads); pitched down
    # past ~-60 deg the turn slides off the tips, which is the motions' knotting move
    hook_pitch_rad: float = math.radians(75.0)
    # hands this high above the table at the start (0.22 left the wrists 1-4 cm above the table)
    initial_tcp_height_m: float = 0.32
    # where the rope crosses the left gripper's fingers, from the palm face along the fingers (m):
    # the base turn ends 14 mm out, short of the handed-over end at 22 mm (pads: 10-45 mm)
    hook_base_m: float = 0.008
    hook_tip_m: float = 0.038
    hook_mid_m: float = 0.024
    # the overhand's crossed start: the right tail over to the left hand, along its finger gap to
    # this far from the palm face (short of the left turn, inside the pads), arched this much above
    # the straight line between the hands; the rope is a 2.2 m stretch centred on the box up to
    # where it rises to the right hand, then the laid tail (its length follows from the path). 1.8,
    # not 1.6: the longer left tail lies on the table, whose friction keeps it from being fed through
    # the knot while the hands hold it (the knot read as the hands hold it before the judge: 18/20
    # development seeds with 1.8, 9/9 without the set-down; 1.6: 7/10, 3/5 with the set-down;
    # docs/motions.md, "Session 6"). 2.2 since session 9: with action 2's grasp (the right lets go
    # of the rope it held from the start) little of the left tail was left beyond the knot and on
    # the seeds read the judge's reading rested on where an end lay (1.8 m: 14/20
    # development seeds knotted; 2.0 m: 51/60, 5 of the 9 failures such end artifacts; 2.2 m
    # knotted 8 of those 9; docs/motions.md, "Session 9")
    handover_depth_m: float = 0.022
    handover_arc_m: float = 0.06
    handover_base_length_m: float = 2.2
    # the left turn of the overhand wound the other way round the fingers (mirrored in the gripper's
    # up axis): with it the turn slid over the handed-over end is a trefoil, without it an unknot
    overhand_left_turn_mirrored: bool = True
    # the bowknot's start (session 14; docs/motions.md "The bowknot's proximity grasp"): the left
    # hand level (``bow_left_pitch_rad``: the right can then reach in beside it; with the left at
    # the hook pitch every level pose of the right near the centre overlapped the left wrist), a
    # turn at each hand's finger base (the right's wound as the left's: the other way round, no
    # bows), the right tail arched ``bow_arch_m`` above the hands' midpoint over to the left hand
    # and laid as a bight along its finger gap, the apex ``bow_bight_depth_m`` from the palm face
    # (short of the turn: the withdrawal slides the turn over the bight), the legs
    # ``bow_bight_legs_m`` apart along the gripper's up axis, hanging ``bow_tail_m`` below the
    # fingertips; the left tail laid ``bow_left_tail_m`` from the left turn over the box's top
    # (the strand the right grasps in action 2, guided by its proximity sensor), down the box's
    # outer side and along the table. An 18 cm arch, not 10: 4 of 6 bows against 2 of 7
    # (development seeds, docs/motions.md). ``bow_arch_forward_m``: the arch's top this far
    # forward (+x) of the hands' midpoint. Laid above it, the arch sags and on some seeds its leg
    # rising to the left's fingertips hangs within a centimetre of the left tail, where the
    # right's grasp takes both; 6 cm forward saved those seeds but lost others (15 of 18 bows on
    # development seeds 20020-20037 against 14 of 18: not adopted, docs/motions.md). False: the
    # sessions 1-10 bow start, both tails hanging from their own turns.
    bow_grasp_start: bool = True
    bow_left_pitch_rad: float = 0.0
    bow_left_tail_m: float = 0.60
    bow_arch_m: float = 0.18
    bow_arch_forward_m: float = 0.0
    bow_bight_depth_m: float = 0.022
    bow_bight_legs_m: float = 0.008
    bow_tail_m: float = 0.60
    # the twist: the hanging ends swing forward by this angle from vertical (rad)
    twist_rad: float = math.radians(25.0)
    bow_twist_rad: float = math.radians(-25.0)
    settle_s: float = 1.5


@dataclass(frozen=True)
class Randomisation:
    """What a seed varies, as half-ranges of uniform draws (docs/world.md)."""

    hang_shift_m: float = 0.02  # where the rope hangs on the fingers, along the rope
    twist_rad: float = math.radians(20.0)
    friction_frac: float = 0.20  # rope friction x (1 +- this)
    damping_frac: float = 0.20  # rope linear and angular damping x (1 +- this)
    box_xy_m: float = 0.01
    light_azimuth_rad: float = math.radians(60.0)
    light_elevation_rad: tuple[float, float] = (math.radians(35.0), math.radians(80.0))
    light_colour_frac: float = 0.10
    ambient: tuple[float, float] = (0.45, 0.70)
    pixel_noise_std: tuple[float, float] = (1.0, 4.0)


@dataclass(frozen=True)
class Variation:
    """One seed's draw of :class:`Randomisation`."""

    hang_shift_m: float  # > 0: the rope slid towards the left hand (longer left tail)
    twist_left_rad: float
    twist_right_rad: float
    friction_scale: float
    damping_scale: float
    box_offset_xy_m: tuple[float, float]
    lighting: Lighting


NOMINAL = Variation(0.0, 0.0, 0.0, 1.0, 1.0, (0.0, 0.0), Lighting())


def sample_variation(rng: np.random.Generator, r: Randomisation | None = None) -> Variation:
    """Draw a seed's variation; the order of draws is fixed (changing it changes every seed)."""
    r = r or Randomisation()

    def u(half: float) -> float:
        return float(rng.uniform(-half, half))

    shift = u(r.hang_shift_m)
    twist_l, twist_r = u(r.twist_rad), u(r.twist_rad)
    friction, damping = 1.0 + u(r.friction_frac), 1.0 + u(r.damping_frac)
    box = (u(r.box_xy_m), u(r.box_xy_m))
    az = math.radians(200.0) + u(r.light_azimuth_rad)
    el = float(rng.uniform(*r.light_elevation_rad))
    direction = (math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el))
    colour = tuple(float(np.clip(1.0 + u(r.light_colour_frac), 0.0, 1.0)) for _ in range(3))
    lighting = Lighting(
        direction=direction,
        colour=colour,  # type: ignore[arg-type]
        ambient=float(rng.uniform(*r.ambient)),
        diffuse=0.5,
        pixel_noise_std=float(rng.uniform(*r.pixel_noise_std)),
    )
    return Variation(shift, twist_l, twist_r, friction, damping, box, lighting)


_ROPE_FIELDS = {
    "length_m",
    "diameter_m",
    "links",
    "mass_per_link_kg",
    "friction",
    "rolling_friction",
    "spinning_friction",
    "linear_damping",
    "angular_damping",
    "bend_stiffness_nm_per_rad",
    "bend_yield_nm",
    "bend_set_rad",
    "bending",  # "solver" or "torque" (a name, not a number: compares the two models)
}


def rope_params(spec: TrialSpec, variation: Variation) -> RopeParams:
    """The rope of a spec: colour by rope kind (or ``rope_rgb``), physics overrides, seed's scales."""
    unknown = set(spec.rope_params) - _ROPE_FIELDS
    if unknown:
        raise ValueError(f"rope_params: unknown {sorted(unknown)}; known: {sorted(_ROPE_FIELDS)}")
    base = RopeParams()
    values = {
        "friction": base.friction,
        "linear_damping": base.linear_damping,
        "angular_damping": base.angular_damping,
    }
    for k, v in spec.rope_params.items():
        if k == "bending":
            values[k] = str(v)
            continue
        try:
            values[k] = float(v)
        except (TypeError, ValueError):
            raise ValueError(f"rope_params: {k} takes a number, got {v!r}") from None
    if "links" in values:
        values["links"] = int(values["links"])
    elif "length_m" in values:
        # a longer or shorter rope of the same cord: the link length (and so its physics) stays
        values["links"] = max(3, round(float(values["length_m"]) / base.spacing_m))
    values["friction"] *= variation.friction_scale
    values["linear_damping"] *= variation.damping_scale
    values["angular_damping"] *= variation.damping_scale
    if spec.rope_rgb is not None:
        rgba = (*[float(c) for c in spec.rope_rgb], 1.0)
        first = second = rgba
    elif spec.rope == "white":
        first = second = WHITE
    else:
        first, second = RED, BLUE
    return RopeParams(rgba_first_half=first, rgba_second_half=second, **values)  # type: ignore[arg-type]


@functools.lru_cache(maxsize=8)
def initial_posture(geometry: SceneGeometry, knot: str = "overhand") -> np.ndarray:
    """The robot's 14 joints at the start of a ``knot`` trial: TCPs at the work pose, fingers
    pitched up as hooks (the bowknot's left hand at ``bow_left_pitch_rad``, level)."""
    z = geometry.table_top_z_m + geometry.initial_tcp_height_m
    lx, ly, _ = rb.WORK_POSE.left_tcp_m
    rx, ry, _ = rb.WORK_POSE.right_tcp_m
    left_pitch = geometry.hook_pitch_rad
    if knot == "bowknot" and geometry.bow_grasp_start:
        left_pitch = geometry.bow_left_pitch_rad

    def approach(pitch_rad: float) -> tuple[float, float, float]:
        return (math.cos(pitch_rad), 0.0, math.sin(pitch_rad))

    left = rb.grasp_pose((lx, ly, z), approach(left_pitch), rb.WORK_POSE.left_finger_axis)
    right = rb.grasp_pose((rx, ry, z), approach(geometry.hook_pitch_rad), rb.WORK_POSE.right_finger_axis)
    sol = rb.solve_posture(
        left,
        right,
        rb.HOME_Q,
        left_opening_m=geometry.initial_opening_m,
        right_opening_m=geometry.initial_opening_m,
    )
    if not sol.success:
        raise ValueError(
            f"the initial {knot} posture is out of reach; check SceneGeometry.hook_pitch_rad and bow_left_pitch_rad"
        )
    q = sol.q.copy()
    q.setflags(write=False)
    return q


def _finger_frame(side: rb.Side, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """TCP position, approach axis, finger axis and the gripper's 'up' axis (its x axis, which is
    mirrored between the hands, turned to whichever side faces up) in the world."""
    T = rb.fk(side, q[rb.arm_slice(side)], "tcp")
    up = -T[:3, 0]
    return T[:3, 3], T[:3, 2], T[:3, 1], up if up[2] >= 0 else -up


def _palm_face(tcp: np.ndarray, approach: np.ndarray) -> np.ndarray:
    """The point of the palm's front face between the fingers, where the fingers' length starts."""
    grip = rb.GRIPPER
    return tcp - approach * (grip.finger_length_m - 0.5 * grip.pad_length_m)


def _wrap(
    side: rb.Side,
    q: np.ndarray,
    along_m: float,
    advance_m: float,
    turns: float,
    opening_m: float,
    radius_m: float,
    mirrored: bool = False,
) -> np.ndarray:
    """The rope wound round both fingers of a hand: (n, 3) points from the inner side, over the top
    and outward first, ``turns`` times round, ``advance_m`` further along the fingers per turn.

    ``mirrored``: the same turn reflected in the gripper's up axis (under the fingers first), which
    winds it the other way round (the other chirality of the turn)."""
    tcp, approach, finger_axis, up = _finger_frame(side, q)
    g = rb.GRIPPER
    palm_face = _palm_face(tcp, approach)
    # ellipse round the two fingers' rectangle, loose enough not to start inside them
    half_out = (0.5 * opening_m + g.pad_thickness_m + g.finger_thickness_m + radius_m + 0.002) * 1.2
    half_up = (0.5 * g.finger_width_m + radius_m + 0.001) * 1.35
    outward = finger_axis if float(np.dot(finger_axis, np.array([0.0, tcp[1], 0.0]))) > 0 else -finger_axis
    theta = np.linspace(math.pi, math.pi - 2 * math.pi * turns, max(8, int(64 * turns)))
    progress = (math.pi - theta) / (2 * math.pi)
    centre = palm_face + approach * along_m
    sign = -1.0 if mirrored else 1.0
    return (
        centre[None]
        + np.outer(np.cos(theta), outward) * half_out
        + np.outer(sign * np.sin(theta), up) * half_up
        + np.outer(progress * advance_m, approach)
    )


def _under_the_box(variation: Variation, g: SceneGeometry, r: float) -> tuple[np.ndarray, np.ndarray, float]:
    """Where the rope's middle enters and leaves the tunnel under the box (left side, right side),
    lying on the table, and the height of a rope lying on the table."""
    bx = g.box_centre_xy_m[0] + variation.box_offset_xy_m[0]
    by = g.box_centre_xy_m[1] + variation.box_offset_xy_m[1]
    hy = g.box_half_extents_m[1]
    floor_z = g.table_top_z_m + r + 0.0005
    return np.array([bx, by + hy + 2 * r, floor_z]), np.array([bx, by - hy - 2 * r, floor_z]), floor_z


def initial_rope_polyline(
    spec: TrialSpec, variation: Variation, geometry: SceneGeometry, params: RopeParams, q: np.ndarray
) -> np.ndarray:
    """The (n, 3) polyline the rope is laid along before it settles: left end first.

    Path: left tail hanging inside the left hand -> wound once round its fingers -> down to the
    table beside the box -> under the box -> up to the right hand -> wound once round its fingers ->
    right tail. A tail longer than the drop from its hand to the table (a rope longer than the
    default 1.2 m) reaches the table and lies on it, running outward. The path is longer than the
    rope; the rope is the stretch of ``params.length_m`` centred on the box, moved along the path
    by the seed's hang shift.
    """
    r = params.radius_m
    g = geometry
    bow = spec.knot == "bowknot"
    if bow:
        left_along, left_advance = g.hook_mid_m, g.wrap_advance_m
    else:
        left_along, left_advance = {
            1: (g.hook_base_m, g.hook_advance_m),
            2: (g.hook_base_m, g.hook_diagonal_advance_m),
            3: (g.hook_tip_m, g.hook_tip_advance_m),
        }[spec.pattern or 1]
    twist = g.bow_twist_rad if bow else g.twist_rad
    mirrored = not bow and g.overhand_left_turn_mirrored
    left_wrap = _wrap("left", q, left_along, left_advance, g.wrap_turns, g.initial_opening_m, r, mirrored)
    right_wrap = _wrap("right", q, g.hook_mid_m, g.wrap_advance_m, g.wrap_turns, g.initial_opening_m, r)
    box_left, box_right, floor_z = _under_the_box(variation, g, r)

    def tail(start: np.ndarray, twist_rad: float, length_m: float, outward_y: float) -> list[np.ndarray]:
        # the end hangs from the wrap, swung forward (+x) by the twist; a tail longer than the
        # drop to the table lies on it, running on outward (never laid inside the table)
        direction = np.array([math.sin(twist_rad), 0.0, -math.cos(twist_rad)])
        drop = (start[2] - floor_z) / max(1e-6, -direction[2])
        if drop >= length_m:
            return [start + direction * length_m]
        touch = start + direction * drop
        return [touch, touch + np.array([0.0, outward_y, 0.0]) * (length_m - drop)]

    tail_len = 0.8  # longer than any rope's tail: the cut below decides the real one
    left_tail = tail(left_wrap[-1], twist + variation.twist_left_rad, tail_len, 1.0)
    right_tail = tail(right_wrap[-1], twist + variation.twist_right_rad, tail_len, -1.0)
    path = [*left_tail[::-1], *left_wrap[::-1], box_left, box_right, *right_wrap, *right_tail]
    dense = _dense(path, step_m=0.004)
    seg = np.linalg.norm(np.diff(dense, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    # centre of the rope under the box, moved by the hang shift (a longer left tail pulls it left)
    i_l, i_r = path_index(dense, box_left), path_index(dense, box_right)
    box_mid_s = 0.5 * (s[i_l] + s[i_r])
    start_s = box_mid_s - 0.5 * params.length_m - variation.hang_shift_m
    start_s = float(np.clip(start_s, 0.0, s[-1] - params.length_m))
    # chords cut corners (a 20 mm chord round the ~1 cm wrap loses several mm a turn): spare length,
    # the far end beyond the rope is cut off by the Rope
    keep = (s >= start_s) & (s <= start_s + params.length_m + 0.25)
    out = dense[keep]
    if polyline_length_m(out) < params.length_m:
        raise ValueError("initial rope path is shorter than the rope; the scene geometry is inconsistent")
    return out


def initial_openings(spec: TrialSpec, geometry: SceneGeometry) -> tuple[float, float]:
    """The grippers' commanded openings (left, right) while the initial state settles (m): the
    overhand's right hand closes on the rope laid between its pads; otherwise both hook open."""
    if spec.knot == "overhand":
        return geometry.initial_opening_m, 0.0
    return geometry.initial_opening_m, geometry.initial_opening_m


#: a rope laid with 20 mm chords along a path is about this much shorter end to end than the path
#: (the corners of the two turns): the handed-over rope has this much less than the path's length
_CHORD_LOSS_M = 0.06


def _dense(points: list[np.ndarray], step_m: float = 0.003) -> np.ndarray:
    """The polyline through ``points`` with a point every ``step_m`` or less (the last one kept)."""
    pts = [np.asarray(p, dtype=float) for p in points]
    return np.concatenate(
        [
            np.linspace(a, b, max(2, int(np.linalg.norm(b - a) / step_m)), endpoint=False)
            for a, b in zip(pts[:-1], pts[1:], strict=True)
        ]
        + [pts[-1][None]]
    )


def initial_rope(
    spec: TrialSpec, variation: Variation, geometry: SceneGeometry, params: RopeParams, q: np.ndarray
) -> tuple[RopeParams, np.ndarray]:
    """The rope and the polyline it is laid along at the start (left end first).

    Bowknot: :func:`initial_rope_polyline` as it is. Overhand: the crossed start. The nominal
    ``handover_base_length_m`` stretch up to where it rises to the right hand, then up between the
    right pads (the right holds it: :func:`initial_openings`), over to the left hand (arched), in
    over the left fingertips and down the finger gap to ``handover_depth_m`` from the palm face.
    The rope's length follows from that path (the left tail is what the hang shift leaves it); a
    ``length_m`` or ``links`` in the spec's rope_params keeps the handed-over end where it is and
    shortens or lengthens the left tail instead.
    """
    if spec.knot == "bowknot" and geometry.bow_grasp_start:
        fixed = "length_m" in spec.rope_params or "links" in spec.rope_params
        return _bow_grasp_start(variation, geometry, params, q, int(params.links) if fixed else None)
    if spec.knot != "overhand":
        return params, initial_rope_polyline(spec, variation, geometry, params, q)
    g = geometry
    base_links = max(3, round(g.handover_base_length_m / params.spacing_m))
    base = replace(params, length_m=g.handover_base_length_m, links=base_links)
    poly = initial_rope_polyline(spec, variation, g, base, q)
    right_wrap = _wrap(
        "right", q, g.hook_mid_m, g.wrap_advance_m, g.wrap_turns, g.initial_opening_m, params.radius_m
    )
    # the rope rises from the box to the right hand and runs between its pads (across the finger
    # gap, along the gripper's up axis) instead of round its fingers: the right holds it
    k = max(1, path_index(poly, right_wrap[0]) - 8)
    r_tcp, _, _, r_up = _finger_frame("right", q)
    tcp, approach, _, _ = _finger_frame("left", q)
    grip = rb.GRIPPER
    palm_face = _palm_face(tcp, approach)
    above_tips = palm_face + approach * (grip.finger_length_m + 0.03)
    arc_top = 0.5 * (r_tcp + above_tips) + np.array([0.0, 0.0, g.handover_arc_m])
    laid = _dense(
        [
            poly[k],
            r_tcp - r_up * 0.03,
            r_tcp + r_up * 0.03,
            arc_top,
            above_tips,
            palm_face + approach * g.handover_depth_m,
        ]
    )
    path = np.concatenate([poly[:k], laid])
    spacing = params.spacing_m
    fixed = "length_m" in spec.rope_params or "links" in spec.rope_params
    if fixed:
        links = int(params.links)
    else:
        links = int(round((polyline_length_m(path) - _CHORD_LOSS_M) / spacing))
    # walk the chain back from the handed-over end, so that the end lies exactly where it is laid
    # (a chain walked from the left end lands a centimetre or two off); the left tail takes the rest.
    # Chords lose a little more on some seeds' paths than the allowance: a link less then.
    joints = None
    for n in (links,) if fixed else (links, links - 1, links - 2):
        try:
            joints = resample_chain(path[::-1], n, spacing)[::-1]
            links = n
            break
        except ValueError:
            continue
    if joints is None:
        raise ValueError(
            f"rope_params: {links * spacing:.3f} m of rope is longer than the crossed start's path allows"
        )
    return replace(params, length_m=links * spacing, links=links), np.ascontiguousarray(joints)


def _bight_along_gap(
    side: rb.Side, q: np.ndarray, g: SceneGeometry, tail_m: float, floor_z: float
) -> list[np.ndarray]:
    """A bight laid along ``side``'s finger gap, as the rope comes to it over an arch: in over the
    fingertips (upper leg) to ``bow_bight_depth_m`` from the palm face, back out (lower leg) past the
    tips, then ``tail_m`` more to the end: hanging straight down, and what reaches the table lies on
    it, running forward and outward."""
    tcp, approach, _, up = _finger_frame(side, q)
    grip = rb.GRIPPER
    palm_face = _palm_face(tcp, approach)
    half = 0.5 * g.bow_bight_legs_m
    tips = palm_face + approach * (grip.finger_length_m + 0.005)
    beyond = palm_face + approach * (grip.finger_length_m + 0.03)
    apex = palm_face + approach * g.bow_bight_depth_m
    out = beyond - up * 0.01
    drop = min(tail_m, float(out[2] - floor_z))
    touch = out - np.array([0.0, 0.0, drop])
    outward = 1.0 if side == "left" else -1.0
    along_table = np.array([1.0, outward, 0.0]) / math.sqrt(2.0)
    return [
        beyond + up * 0.01,
        tips + up * half,
        apex + up * half,
        apex - up * half,
        tips - up * half,
        out,
        touch,
        touch + along_table * (tail_m - drop),
    ]


def _bow_grasp_start(
    variation: Variation, g: SceneGeometry, params: RopeParams, q: np.ndarray, links: int | None = None
) -> tuple[RopeParams, np.ndarray]:
    """The bowknot's start (``SceneGeometry.bow_grasp_start``), from the left end: along the table
    to the box's outer (-y) side, up it, over its top, up to the left turn (``bow_left_tail_m``
    from the turn in all), the left turn, down and under the box, up to the right turn, the arch
    over to the left hand, the right tail's bight along the left finger gap, hanging to the right
    end. The seed's hang shift lengthens the left tail (the piece on the table) and shortens the
    right one; the rope is as long as that path (its links follow), or, with ``links`` (a
    ``length_m`` or ``links`` in the spec's rope_params), both tails change to fit that rope."""
    r = params.radius_m
    left_turn = _wrap("left", q, g.hook_base_m, g.hook_advance_m, g.wrap_turns, g.initial_opening_m, r, True)
    right_turn = _wrap(
        "right", q, g.hook_base_m, g.hook_advance_m, g.wrap_turns, g.initial_opening_m, r, True
    )
    box_left, box_right, floor_z = _under_the_box(variation, g, r)
    bx = g.box_centre_xy_m[0] + variation.box_offset_xy_m[0]
    by = g.box_centre_xy_m[1] + variation.box_offset_xy_m[1]
    hy, hz = g.box_half_extents_m[1], g.box_half_extents_m[2]
    top = g.table_top_z_m + 2 * hz + r + 0.002
    # over the box's top from its +y edge to its -y edge, then down its outer side to the table
    edges = [
        np.array([bx, by + hy + r, top]),
        np.array([bx, by - hy - r, top]),
        np.array([bx, by - hy - 2 * r, floor_z]),
    ]
    over_the_box = polyline_length_m(np.array([left_turn[-1], *edges]))
    shift = float(np.clip(variation.hang_shift_m, -0.1, 0.1))
    mid = 0.5 * (_finger_frame("left", q)[0] + _finger_frame("right", q)[0])
    high = mid + np.array([g.bow_arch_forward_m, 0.0, g.bow_arch_m])

    def path(left_tail_m: float, right_tail_m: float) -> np.ndarray:
        on_table = max(0.05, left_tail_m - over_the_box)
        tail = [left_turn[-1], *edges, edges[-1] + np.array([on_table, 0.0, 0.0])]
        right_bight = _bight_along_gap("left", q, g, max(0.02, right_tail_m), floor_z)
        pts = [*tail[::-1], *left_turn[::-1], box_left, box_right, *right_turn, high, *right_bight]
        return _dense(pts, step_m=0.004)

    spacing = params.spacing_m
    left_tail, right_tail = g.bow_left_tail_m + shift, g.bow_tail_m - shift
    dense = path(left_tail, right_tail)
    if links is not None:
        # both tails longer or shorter by half the difference; 20 mm chords cut corners, so a
        # little more until the chain fits
        extra = 0.5 * (links * spacing - polyline_length_m(dense))
        for more in np.arange(0.0, 0.5, 0.01):
            try:
                joints = resample_chain(
                    path(left_tail + extra + more, right_tail + extra + more), links, spacing
                )
            except ValueError:
                continue
            return replace(params, length_m=links * spacing, links=links), np.ascontiguousarray(joints)
        raise ValueError(f"rope_params: {links} links do not fit the bowknot's start")
    # 20 mm chords cut the bight's hairpin and the turns' corners: take the most links that fit
    most = int(polyline_length_m(dense) / spacing)
    for n in range(most, most - 12, -1):
        try:
            joints = resample_chain(dense, n, spacing)
        except ValueError:
            continue
        return replace(params, length_m=n * spacing, links=n), np.ascontiguousarray(joints)
    raise ValueError("the bowknot's start path is shorter than its rope; the scene geometry is inconsistent")


def path_index(points: np.ndarray, target: np.ndarray) -> int:
    """Index of the point of ``points`` nearest ``target``."""
    return int(np.argmin(np.linalg.norm(points - target, axis=1)))
