"""`fleet_wire.mavlink.FrameLayout`: the codec's frames are pymavlink's, byte for byte.

Every message class of the common dialect, on random values of its fields' wire types
(arrays, char fields, extensions, and values that end in zero bytes, which MAVLink 2
truncates), is encoded by `MavlinkCodec.encode` and by pymavlink's own `pack()`; the frames
and the header the message is left with must be the same.
"""

from __future__ import annotations

import copy
import random
import struct
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mav

from fleet_wire.mavlink import MavlinkCodec

_INT_RANGES = {
    "int8_t": (-128, 127), "uint8_t": (0, 255), "int16_t": (-(2**15), 2**15 - 1),
    "uint16_t": (0, 2**16 - 1), "int32_t": (-(2**31), 2**31 - 1), "uint32_t": (0, 2**32 - 1),
    "int64_t": (-(2**63), 2**63 - 1), "uint64_t": (0, 2**64 - 1),
}  # fmt: skip


def _value(rng: random.Random, kind: str, zero: bool) -> object:
    if kind in ("float", "double"):
        return 0.0 if zero else struct.unpack("<f", struct.pack("<f", rng.uniform(-1e6, 1e6)))[0]
    lo, hi = _INT_RANGES[kind]
    return 0 if zero else rng.randint(lo, hi)


def _random_message(cls: Any, rng: random.Random) -> Any:
    """An instance with random field values; each field is zero with probability 1/3 (the
    trailing ones then exercise the truncation)."""
    kwargs: dict[str, object] = {}
    for name, kind, n in zip(
        cls.fieldnames, _types_by_name(cls), _lengths_by_name(cls), strict=True
    ):
        zero = rng.random() < 1 / 3
        if kind == "char":
            text = (
                "" if zero else "".join(rng.choice("abcXYZ09 ") for _ in range(rng.randint(1, n)))
            )
            kwargs[name] = text.encode()
        elif n:
            kwargs[name] = [_value(rng, kind, zero or rng.random() < 0.3) for _ in range(n)]
        else:
            kwargs[name] = _value(rng, kind, zero)
    return cls(**kwargs)


def _types_by_name(cls: Any) -> list[str]:
    return list(cls.fieldtypes)  # pymavlink: in declaration order (fieldnames)


def _lengths_by_name(cls: Any) -> list[int]:
    by = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))  # in wire order
    return [by[n] for n in cls.fieldnames]


@pytest.mark.parametrize("seed", range(3))
def test_every_message_class_encodes_as_pymavlink_does(seed: int) -> None:
    rng = random.Random(seed)
    classes = sorted(mav.mavlink_map.values(), key=lambda c: c.id)
    assert len(classes) > 200
    codec = MavlinkCodec(7, 1)
    reference = mav.MAVLink(None, srcSystem=7, srcComponent=1)
    for cls in classes:
        for _ in range(4):
            message = _random_message(cls, rng)
            twin = copy.copy(message)
            reference.seq = codec._mav.seq
            expected = twin.pack(reference)
            got = codec.encode(message)
            assert got == expected, (cls.msgname, got.hex(), expected.hex())
            assert message.get_srcSystem() == 7 and message.get_srcComponent() == 1
            assert message.get_seq() == twin.get_seq()
            assert mav.MAVLink(None).decode(bytearray(got)).get_type() == cls.msgname


def test_sequence_numbers_advance_and_wrap() -> None:
    codec = MavlinkCodec(3, 1)
    seqs = [codec.encode(mav.MAVLink_heartbeat_message(2, 12, 0, 0, 0, 3))[4] for _ in range(300)]
    assert seqs == [k % 256 for k in range(300)]


def test_an_out_of_range_field_raises_as_pymavlink_does() -> None:
    codec = MavlinkCodec(3, 1)
    with pytest.raises(struct.error):
        codec.encode(mav.MAVLink_heartbeat_message(2, 12, 300, 0, 0, 3))  # base_mode uint8
    with pytest.raises(struct.error):
        mav.MAVLink_heartbeat_message(2, 12, 300, 0, 0, 3).pack(mav.MAVLink(None))
