"""The messages every knotlab service exchanges, as typed dataclasses.

Arrays are numpy arrays with a fixed dtype (declared per field with :func:`array_field`); they
travel as raw bytes beside a small JSON header (see :mod:`knotlab.codec`). Units are in the names.
Joint vectors follow :data:`JOINT_DIM` = 14: left arm 6 joints (rad), left gripper opening (m),
right arm 6 joints (rad), right gripper opening (m).
"""

from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

JOINT_DIM = 14
IMAGE_SHAPE = (128, 128, 3)
KNOTS = ("overhand", "bowknot")
ROPES = ("red-blue", "white", "custom")
CLOCKS = ("lockstep", "realtime")
POLICIES = ("expert", "handcrafted", "cae-lstm")  # what a policy replica can build (knotlab.policy.base)
LEARNED_POLICIES = ("cae-lstm",)  # the policies that load a checkpoint (TrialSpec.model names it)
# a model is one plain folder name (used with fullmatch): no '/', no '..', no leading '.'
_MODEL_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9._-]{0,99}")
PHASES = ("initial", "action1", "action2", "action3", "judge")


class SpecError(ValueError):
    """A TrialSpec asks for something that does not exist; the message names the field."""


def array_field(dtype: str, shape: tuple[int | None, ...], default: Any = None) -> Any:
    """A dataclass field holding a numpy array of ``dtype``; ``None`` in ``shape`` is any length."""
    meta = {"dtype": dtype, "shape": shape}
    if default is None:
        return field(metadata=meta)
    return field(default_factory=default, metadata=meta)


def _empty(dtype: str, *shape: int):
    return lambda: np.zeros(shape, dtype=dtype)


@dataclass
class TrialSpec:
    """What one knot trial is: knot x rope x pattern x seed, plus how it is run."""

    TYPE_ID: ClassVar[int] = 1
    trial_id: str
    knot: str = "overhand"
    rope: str = "red-blue"
    pattern: int | None = None
    seed: int = 0
    randomise: bool = True  # False: the nominal state (what the hand-crafted baseline is tuned on)
    rope_rgb: list[float] | None = None
    rope_params: dict[str, float | str] = field(default_factory=dict)  # RopeParams fields
    clock: str = "lockstep"
    control_hz: float = 5.0
    max_steps: int | None = None
    max_duration_s: float | None = None
    policy: str = ""
    model_id: str = ""
    model: str = ""  # a checkpoint folder under the models root (learned policies); "": the replica's own
    record: bool = True  # False: the recorder writes no file for this trial

    def validated(self) -> TrialSpec:
        """This spec with defaults filled in (pattern 1 for an overhand); raises :class:`SpecError`."""
        if not self.trial_id:
            raise SpecError("trial_id: must not be empty")
        if self.knot not in KNOTS:
            raise SpecError(f"knot: expected one of {KNOTS}, got {self.knot!r}")
        if self.rope not in ROPES:
            raise SpecError(f"rope: expected one of {ROPES}, got {self.rope!r}")
        if self.clock not in CLOCKS:
            raise SpecError(f"clock: expected one of {CLOCKS}, got {self.clock!r}")
        pattern = self.pattern
        if self.knot == "bowknot":
            if pattern is not None:
                raise SpecError("pattern: a bowknot has one initial state; give no pattern for it")
        else:
            pattern = 1 if pattern is None else pattern
            if pattern not in (1, 2, 3):
                raise SpecError(f"pattern: expected 1, 2 or 3 for an overhand knot, got {pattern!r}")
        if self.rope_rgb is not None:
            if len(self.rope_rgb) != 3 or not all(0.0 <= float(c) <= 1.0 for c in self.rope_rgb):
                raise SpecError(f"rope_rgb: expected three floats in [0, 1], got {self.rope_rgb!r}")
        if self.rope == "custom" and self.rope_rgb is None:
            raise SpecError("rope_rgb: a custom rope needs a colour")
        if not 0.1 <= self.control_hz <= 100.0:
            raise SpecError(f"control_hz: expected 0.1-100, got {self.control_hz!r}")
        if self.max_steps is not None and self.max_steps < 1:
            raise SpecError(f"max_steps: expected a positive step count, got {self.max_steps!r}")
        if self.max_duration_s is not None and self.max_duration_s <= 0:
            raise SpecError(f"max_duration_s: expected a positive duration, got {self.max_duration_s!r}")
        if self.model:
            if not isinstance(self.model, str) or not _MODEL_NAME.fullmatch(self.model):
                raise SpecError(
                    "model: expected a checkpoint folder name (letters, digits, '.', '_', '-'; no '/' or "
                    f"'..'), got {self.model!r}"
                )
            if self.policy not in LEARNED_POLICIES:
                raise SpecError(
                    f"model: only for policy {' or '.join(LEARNED_POLICIES)} (a checkpoint folder), "
                    f"not for {self.policy or 'expert'!r}"
                )
        if not isinstance(self.record, bool):
            raise SpecError(f"record: expected true or false, got {self.record!r}")
        return dataclasses.replace(self, pattern=pattern)


@dataclass
class Observation:
    """What the robot senses at one control step: joints, proximity and the body camera."""

    TYPE_ID: ClassVar[int] = 2
    trial_id: str
    step: int
    sim_time_s: float
    joints: np.ndarray = array_field("float64", (JOINT_DIM,), _empty("float64", JOINT_DIM))
    proximity: float = 0.0
    image: np.ndarray = array_field("uint8", IMAGE_SHAPE, _empty("uint8", *IMAGE_SHAPE))
    wall_time_ns: int = 0


@dataclass
class Command:
    """A policy's answer to the observation of ``step``: the next 14 joint targets.

    ``error``: the policy could not answer (an observation it cannot read, a failed inference):
    the trial ends there, unjudged, with this reason; such a command may carry step -1 (an
    observation too broken to read its step)."""

    TYPE_ID: ClassVar[int] = 3
    trial_id: str
    step: int
    targets: np.ndarray = array_field("float64", (JOINT_DIM,), _empty("float64", JOINT_DIM))
    done: bool = False
    phase: str = ""
    wall_time_ns: int = 0
    error: str = ""


@dataclass
class State:
    """Privileged world state (rope and box), for the expert and for analysis only."""

    TYPE_ID: ClassVar[int] = 4
    trial_id: str
    step: int
    sim_time_s: float
    rope_points_m: np.ndarray = array_field("float32", (None, 3), _empty("float32", 0, 3))
    box_pose: np.ndarray = array_field("float64", (7,), _empty("float64", 7))
    grasped_link: list[int] = field(default_factory=lambda: [-1, -1])


@dataclass
class PolicyStep:
    """A policy's internals at one step: hidden state and inference latency."""

    TYPE_ID: ClassVar[int] = 5
    trial_id: str
    step: int
    hidden: np.ndarray = array_field("float32", (None,), _empty("float32", 0))
    latency_s: float = 0.0
    model_id: str = ""


@dataclass
class Event:
    """Something that happened in a trial: a phase change, a grasp made or lost, a warning."""

    TYPE_ID: ClassVar[int] = 6
    trial_id: str
    step: int
    kind: str
    name: str
    sim_time_s: float = 0.0
    detail: dict[str, Any] = field(default_factory=dict)


@dataclass
class Result:
    """The judged outcome of a trial; ``error`` is set when the trial could not be run to the judge."""

    TYPE_ID: ClassVar[int] = 7
    trial_id: str
    success: bool
    knot_found: str = ""
    reason: str = ""
    steps: int = 0
    sim_time_s: float = 0.0
    wall_s: float = 0.0
    invariants: dict[str, Any] = field(default_factory=dict)
    tug: dict[str, Any] = field(default_factory=dict)
    error: str = ""
    missed_deadlines: int = 0
    centreline_m: np.ndarray = array_field("float32", (None, 3), _empty("float32", 0, 3))


MESSAGE_TYPES: tuple[type, ...] = (TrialSpec, Observation, Command, State, PolicyStep, Event, Result)
