"""The wire codec: every message round-trips exactly; garbage is a typed error, never a crash."""

from __future__ import annotations

import dataclasses
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from knotlab.codec import DecodeError, decode, encode, peek_type
from knotlab.messages import (
    IMAGE_SHAPE,
    JOINT_DIM,
    MESSAGE_TYPES,
    Command,
    Event,
    Observation,
    PolicyStep,
    Result,
    SpecError,
    State,
    TrialSpec,
)

ids = st.text(alphabet="abcdefghijklmnopqrstuvwxyz0123456789-_", min_size=1, max_size=20)
finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
json_scalars = st.one_of(st.none(), st.booleans(), st.integers(-(2**53), 2**53), finite, st.text(max_size=20))
json_dicts = st.dictionaries(st.text(max_size=10), json_scalars, max_size=5)


def f64(shape):
    return hnp.arrays(np.float64, shape, elements=finite)


def f32(shape):
    return hnp.arrays(np.float32, shape, elements=st.floats(-1e6, 1e6, width=32))


images = hnp.arrays(np.uint8, IMAGE_SHAPE, elements=st.integers(0, 255), fill=st.integers(0, 255))

messages = st.one_of(
    st.builds(
        TrialSpec,
        trial_id=ids,
        knot=st.sampled_from(["overhand", "bowknot"]),
        pattern=st.one_of(st.none(), st.integers(1, 3)),
        seed=st.integers(0, 2**31),
        rope_rgb=st.one_of(st.none(), st.lists(st.floats(0, 1), min_size=3, max_size=3)),
        rope_params=st.dictionaries(st.sampled_from(["mass_per_link_kg", "friction"]), st.floats(0.001, 1)),
        max_steps=st.one_of(st.none(), st.integers(1, 10_000)),
    ),
    st.builds(
        Observation,
        trial_id=ids,
        step=st.integers(0, 10**6),
        sim_time_s=finite,
        joints=f64((JOINT_DIM,)),
        proximity=finite,
        image=images,
        wall_time_ns=st.integers(0, 2**62),
    ),
    st.builds(
        Command,
        trial_id=ids,
        step=st.integers(0, 10**6),
        targets=f64((JOINT_DIM,)),
        done=st.booleans(),
        phase=st.sampled_from(["", "action1"]),
    ),
    st.builds(
        State,
        trial_id=ids,
        step=st.integers(0, 10**6),
        sim_time_s=finite,
        rope_points_m=st.integers(0, 80).flatmap(lambda n: f32((n, 3))),
        box_pose=f64((7,)),
        grasped_link=st.lists(st.integers(-1, 60), min_size=2, max_size=2),
    ),
    st.builds(
        PolicyStep,
        trial_id=ids,
        step=st.integers(0, 10**6),
        hidden=st.integers(0, 500).flatmap(lambda n: f32((n,))),
        latency_s=finite,
    ),
    st.builds(Event, trial_id=ids, step=st.integers(0, 10**6), kind=ids, name=ids, detail=json_dicts),
    st.builds(
        Result,
        trial_id=ids,
        success=st.booleans(),
        knot_found=st.sampled_from(["", "trefoil", "unknot"]),
        invariants=json_dicts,
        centreline_m=st.integers(0, 80).flatmap(lambda n: f32((n, 3))),
    ),
)


def assert_same(a, b) -> None:
    assert type(a) is type(b)
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            assert y.dtype == x.dtype and y.shape == x.shape
            np.testing.assert_array_equal(x, y)
        else:
            assert x == y, f.name


@settings(max_examples=150, deadline=None)
@given(messages)
def test_every_message_round_trips(msg) -> None:
    frame = encode(msg)
    assert peek_type(frame) is type(msg)
    assert_same(msg, decode(frame))


def test_observation_frame_is_raw_image_plus_small_header() -> None:
    obs = Observation("t1", 3, 0.6, np.arange(14, dtype=np.float64), 0.4, np.full(IMAGE_SHAPE, 7, np.uint8))
    frame = encode(obs)
    image_bytes = int(np.prod(IMAGE_SHAPE))
    assert image_bytes < len(frame) < image_bytes + 112 + 600  # raw image + joints + a short JSON header
    assert decode(frame, Observation).image.tobytes() == obs.image.tobytes()


def test_all_message_types_are_covered() -> None:
    assert {m.TYPE_ID for m in MESSAGE_TYPES} == set(range(1, 8))


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=400))
def test_random_bytes_raise_decode_error(data: bytes) -> None:
    try:
        decode(data)
    except DecodeError as exc:
        assert exc.reason
    # a random byte string that happens to parse is fine; anything but DecodeError would fail


@settings(max_examples=200, deadline=None)
@given(messages, st.data())
def test_truncated_and_corrupted_frames_raise_decode_error(msg, data) -> None:
    frame = encode(msg)
    cut = data.draw(st.integers(0, len(frame) - 1))
    with pytest.raises(DecodeError):
        decode(frame[:cut])
    pos = data.draw(st.integers(0, len(frame) - 1))
    corrupted = bytearray(frame)
    corrupted[pos] ^= 0xFF
    try:
        decode(bytes(corrupted))
    except DecodeError:
        pass


@pytest.mark.parametrize(
    ("payload", "reason"),
    [
        (b"", "truncated"),
        (b'{"json": "from someone else"}', "foreign"),
        (b"KL\x09\x02\x00\x00\x00\x00", "version"),
        (b"KL\x01\x63\x00\x00\x00\x00", "unknown_type"),
        (b"KL\x01\x02\x05\x00\x00\x00nope!", "bad_header"),
    ],
)
def test_decode_error_reasons(payload: bytes, reason: str) -> None:
    with pytest.raises(DecodeError) as info:
        decode(payload)
    assert info.value.reason == reason


def test_wrong_type_and_wrong_shape_are_refused() -> None:
    cmd = encode(Command("t", 1, np.zeros(14)))
    with pytest.raises(DecodeError) as info:
        decode(cmd, Observation)
    assert info.value.reason == "wrong_type"
    bad = Command("t", 1, np.zeros(13))
    with pytest.raises(DecodeError) as info:
        decode(encode(bad))
    assert info.value.reason == "bad_shape"


def test_wrong_scalar_type_is_refused() -> None:
    frame = encode(Event("t", 1, "phase", "action1"))
    header = frame[8:].replace(b'"step":1', b'"step":"x"')
    tampered = frame[:4] + struct.pack("<I", len(header)) + header
    with pytest.raises(DecodeError) as info:
        decode(tampered)
    assert info.value.reason == "bad_field"


def test_spec_validation_names_the_field() -> None:
    assert TrialSpec("t", knot="overhand").validated().pattern == 1
    with pytest.raises(SpecError, match="pattern"):
        TrialSpec("t", knot="bowknot", pattern=2).validated()
    with pytest.raises(SpecError, match="pattern"):
        TrialSpec("t", knot="overhand", pattern=4).validated()
    with pytest.raises(SpecError, match="knot"):
        TrialSpec("t", knot="granny").validated()
    with pytest.raises(SpecError, match="rope_rgb"):
        TrialSpec("t", rope_rgb=[2.0, 0, 0]).validated()
    with pytest.raises(SpecError, match="max_steps"):
        TrialSpec("t", max_steps=0).validated()


def test_spec_model_and_record_are_validated_and_travel() -> None:
    spec = TrialSpec("t", policy="cae-lstm", model="exp1", record=False).validated()
    back = decode(encode(spec), TrialSpec)
    assert (back.model, back.record) == ("exp1", False)
    assert TrialSpec("t").record is True and TrialSpec("t").model == ""  # the replica's own checkpoint
    for bad in ("../exp1", "a/b", "..", ".hidden", "a b", "x" * 101):
        with pytest.raises(SpecError, match="model: expected a checkpoint folder name"):
            TrialSpec("t", policy="cae-lstm", model=bad).validated()
    for policy in ("expert", "handcrafted", ""):
        with pytest.raises(SpecError, match="model: only for policy cae-lstm"):
            TrialSpec("t", policy=policy, model="exp1").validated()
    with pytest.raises(SpecError, match="record"):
        TrialSpec("t", record="no").validated()  # type: ignore[arg-type]
