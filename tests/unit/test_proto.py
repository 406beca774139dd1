"""Message contracts: exact round trips, exported schemas, and typed errors for bad bytes."""

from __future__ import annotations

import json
import math
from typing import Any

import jsonschema
import msgspec
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from proto import codec, keys
from proto.arrays import Array, ArraySizeError
from proto.messages import ALL_MESSAGES, LaserScan, Message, OccupancyGrid, Odometry, PositionGoal

_DTYPES = ["|i1", "|u1", "<i4", "<f4", "<f8"]


@st.composite
def arrays(draw: st.DrawFn) -> Array:
    dtype = draw(st.sampled_from(_DTYPES))
    shape = tuple(draw(st.lists(st.integers(0, 5), min_size=1, max_size=3)))
    n = int(np.prod(shape)) * np.dtype(dtype).itemsize
    return Array(dtype=dtype, shape=shape, data=draw(st.binary(min_size=n, max_size=n)))  # type: ignore[arg-type]


def strategy(t: msgspec.inspect.Type) -> st.SearchStrategy[Any]:
    """A hypothesis strategy for any msgspec type used in proto (derived, not hand-listed)."""
    mi = msgspec.inspect
    if isinstance(t, mi.FloatType):
        lo = t.ge if t.ge is not None else (t.gt if t.gt is not None else -1e9)
        return st.floats(
            min_value=lo,
            max_value=1e9,
            allow_nan=False,
            allow_infinity=False,
            exclude_min=t.gt is not None,
        )
    if isinstance(t, mi.IntType):
        return st.integers(min_value=t.ge if t.ge is not None else -(2**40), max_value=2**62)
    if isinstance(t, mi.StrType):
        return st.text(max_size=20)
    if isinstance(t, mi.BoolType):
        return st.booleans()
    if isinstance(t, mi.LiteralType):
        return st.sampled_from(t.values)
    if isinstance(t, mi.NoneType):
        return st.none()
    if isinstance(t, mi.UnionType):
        return st.one_of([strategy(x) for x in t.types])
    if isinstance(t, mi.DictType):
        return st.dictionaries(strategy(t.key_type), strategy(t.value_type), max_size=4)
    if isinstance(t, mi.TupleType):
        return st.tuples(*[strategy(x) for x in t.item_types])
    if isinstance(t, mi.VarTupleType):
        return st.lists(strategy(t.item_type), max_size=4).map(tuple)
    if isinstance(t, mi.StructType):
        if t.cls is Array:
            return arrays()
        return st.builds(t.cls, **{f.name: strategy(f.type) for f in t.fields})
    raise NotImplementedError(f"no strategy for {t}")


def messages_of(tp: type[Message]) -> st.SearchStrategy[Message]:
    return strategy(msgspec.inspect.type_info(tp))


@pytest.mark.parametrize("tp", ALL_MESSAGES, ids=lambda t: t.__name__)
def test_every_message_round_trips_exactly(tp: type[Message]) -> None:
    @settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
    @given(messages_of(tp))
    def check(msg: Message) -> None:
        assert codec.decode_as(tp, codec.encode(msg)) == msg
        assert codec.from_json(tp, codec.to_json(msg)) == msg

    check()


@pytest.mark.parametrize("tp", ALL_MESSAGES, ids=lambda t: t.__name__)
def test_exported_schema_is_a_root_object_that_validates_real_instances(tp: type[Message]) -> None:
    schema = codec.json_schema(tp)
    assert schema["type"] == "object" and "$ref" not in schema
    jsonschema.Draft202012Validator.check_schema(schema)

    @settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
    @given(messages_of(tp))
    def check(msg: Message) -> None:
        jsonschema.validate(json.loads(codec.to_json(msg)), schema)

    check()


def test_schema_rejects_a_wrong_json_form() -> None:
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate({"x": "east"}, codec.json_schema(Odometry))


def test_every_topic_key_is_well_formed_and_maps_back_to_its_type() -> None:
    for topic in keys.TOPICS:
        key = topic.key("r2")
        assert key.startswith("footpath/r2/") and key.count("/") == 3
        assert keys.type_for_key(key) is topic.type
    assert keys.type_for_key("footpath/digit/mapper/diagnostics").__name__ == "Diagnostics"
    for bad in (
        "footpath/Digit/sim/pose",
        "footpath/digit/sim",
        "other/digit/sim/pose",
        "footpath/digit/sim/po-se",
    ):
        with pytest.raises(keys.KeyExprError):
            keys.type_for_key(bad)
    with pytest.raises(keys.KeyExprError):
        keys.POSE.key("bad robot")


POSE_KEY = keys.POSE.key()
SCAN_KEY = keys.SCAN.key()


@pytest.mark.parametrize(
    ("key", "payload", "fragment"),
    [
        (POSE_KEY, b"\xc1\xc1 not msgpack", "malformed"),
        (POSE_KEY, codec.encode(Odometry(x=1.0, y=0.0, yaw=0.0))[:-3], "truncated"),
        (POSE_KEY, msgspec.msgpack.encode({"x": "east"}), "Expected `float`"),
        (POSE_KEY, msgspec.msgpack.encode({"x": math.nan, "y": 0.0, "yaw": 0.0}), "must be finite"),
        (POSE_KEY, msgspec.msgpack.encode({"header": {"seq": -1}}), ">= 0"),
        (POSE_KEY, msgspec.msgpack.encode({"resolution_m": 0.05, "data": b""}), "unknown field"),
        (keys.GOAL.key(), msgspec.msgpack.encode({"goal_id": "g"}), "missing required field `x`"),
        (
            SCAN_KEY,
            msgspec.msgpack.encode({"ranges": {"dtype": "<f4", "shape": [10], "data": b"\0" * 39}}),
            "needs 40 bytes",
        ),
        (
            SCAN_KEY,
            msgspec.msgpack.encode({"ranges": {"dtype": ">f4", "shape": [1], "data": b"\0" * 4}}),
            "dtype",
        ),
        (SCAN_KEY, msgspec.msgpack.encode([1, 2, 3]), "Expected `object`"),
        (
            "footpath/digit/nobody/knows",
            codec.encode(Odometry(x=0.0, y=0.0, yaw=0.0)),
            "no message type",
        ),
    ],
    ids=[
        "garbage",
        "truncated",
        "wrong-type",
        "nan",
        "negative-seq",
        "unknown-field",
        "goal-without-x",
        "array-size",
        "big-endian",
        "array-not-object",
        "unknown-key",
    ],
)
def test_bad_payloads_raise_the_typed_error_naming_key_and_reason(
    key: str, payload: bytes, fragment: str
) -> None:
    with pytest.raises(codec.ProtoDecodeError) as info:
        codec.decode(key, payload)
    assert info.value.key == key
    assert fragment in info.value.reason


def test_non_finite_values_are_refused_at_construction_too() -> None:
    with pytest.raises(ValueError, match="finite"):
        PositionGoal(x=math.inf, y=0.0)


def test_array_helpers_round_trip_numpy_and_reject_wrong_sizes() -> None:
    a = np.arange(12, dtype=np.float64).reshape(3, 4)
    packed = Array.from_numpy(a)
    assert packed.dtype == "<f8" and packed.shape == (3, 4)
    np.testing.assert_array_equal(packed.to_numpy((3, None)), a)
    with pytest.raises(ArraySizeError):
        packed.to_numpy((None, 2))
    with pytest.raises(ArraySizeError):
        Array(dtype="<f8", shape=(2,), data=b"\0" * 15)
    big_endian = np.arange(3, dtype=">i4")
    np.testing.assert_array_equal(Array.from_numpy(big_endian).to_numpy(), big_endian)
    grid = OccupancyGrid(data=Array.from_numpy(np.full((2, 3), -1, np.int8)))
    assert (
        codec.decode_as(OccupancyGrid, codec.encode(grid)).data.to_numpy().tolist()
        == [[-1] * 3] * 2
    )
    scan = LaserScan(ranges=Array.from_numpy(np.array([np.nan, 1.0], np.float32)))
    assert np.isnan(codec.decode_as(LaserScan, codec.encode(scan)).ranges.to_numpy()[0])
