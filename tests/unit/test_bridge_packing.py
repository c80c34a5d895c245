"""The bridge's datagram packing (`sim.bridge.DatagramPacker`): what a burst of samples
becomes on UDP. Properties: nothing lost, reordered or split; no datagram over the limit
unless one sample alone is longer; a sample that comes alone goes alone."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from sim.bridge import MAX_DATAGRAM_BYTES, DatagramPacker

samples = st.lists(st.binary(min_size=1, max_size=400), max_size=40)


def _pack(packer: DatagramPacker, chunks: list[bytes]) -> list[bytes]:
    out: list[bytes] = []
    for chunk in chunks:
        out += packer.add(chunk)
    last = packer.flush()
    return out if last is None else [*out, last]


@given(samples, st.integers(min_value=1, max_value=2000))
def test_packing_keeps_every_byte_in_order_and_whole_samples(
    chunks: list[bytes], max_bytes: int
) -> None:
    datagrams = _pack(DatagramPacker(max_bytes), chunks)
    assert b"".join(datagrams) == b"".join(chunks)  # nothing lost or reordered
    # every datagram is a run of whole samples (frames are never split)
    k = 0
    for datagram in datagrams:
        run = b""
        while len(run) < len(datagram):
            run += chunks[k]
            k += 1
        assert run == datagram
        assert len(datagram) <= max_bytes or datagram in chunks  # over: one sample alone
    assert k == len(chunks)


@given(samples)
def test_a_sample_alone_goes_at_once_and_the_packer_is_then_empty(chunks: list[bytes]) -> None:
    packer = DatagramPacker()
    for chunk in chunks:  # one by one, flushed each time: as the bridge does when idle
        assert packer.add(chunk) == []
        assert packer.flush() == chunk
        assert packer.flush() is None


def test_a_burst_of_eighteen_vehicles_fills_few_datagrams() -> None:
    burst = [bytes(60) * 3 for _ in range(18)]  # 18 samples of three 60-byte frames
    datagrams = _pack(DatagramPacker(), burst)
    assert len(datagrams) == 3 and all(len(d) <= MAX_DATAGRAM_BYTES for d in datagrams)


def test_the_limit_must_be_positive() -> None:
    with pytest.raises(ValueError, match="max_bytes"):
        DatagramPacker(0)
