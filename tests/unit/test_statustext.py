"""STATUSTEXT chunking, sender and receiver: `statustext_messages` and `StatustextAssembler`."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from fleet_wire.mavlink import StatustextAssembler, mav, statustext_messages

pytestmark = pytest.mark.unit

_TEXT = st.text(alphabet=st.characters(min_codepoint=32, max_codepoint=126), max_size=230)


def _wire(messages: list[mav.MAVLink_statustext_message]) -> list[tuple[bytes, int, int]]:
    """(text field as it crosses the wire, id, chunk_seq) of each message (via pymavlink)."""
    out = []
    for m in messages:
        frame = m.pack(mav.MAVLink(None, srcSystem=1, srcComponent=1))
        decoded = mav.MAVLink(None).decode(bytearray(frame))
        text = decoded.text if isinstance(decoded.text, bytes) else decoded.text.encode()
        out.append((text, decoded.id, decoded.chunk_seq))
    return out


@given(texts=st.lists(_TEXT, min_size=1, max_size=4))
def test_every_text_comes_back_whole_even_with_two_senders_interleaved(texts: list[str]) -> None:
    """Two senders' chunks interleaved, message by message: each text back exactly once."""
    assembler = StatustextAssembler()
    streams = {
        sender: [w for i, t in enumerate(texts) for w in _wire(statustext_messages(6, t, i + 1))]
        for sender in ("a", "b")
    }
    got: dict[str, list[str]] = {"a": [], "b": []}
    for k in range(max(len(s) for s in streams.values())):
        for sender, stream in streams.items():
            if k < len(stream):
                got[sender] += assembler.feed(sender, *stream[k])
    assert got == {"a": texts, "b": texts}


def test_a_lost_chunk_is_marked_and_the_rest_still_arrives() -> None:
    text = "".join(chr(65 + k % 26) for k in range(120))  # 3 chunks: 50 + 50 + 20
    chunks = _wire(statustext_messages(4, text, 7))
    assembler = StatustextAssembler()
    assert assembler.feed(1, *chunks[0]) == []
    assert assembler.feed(1, *chunks[2]) == [text[:50] + " [...]", "[...] " + text[100:]]
    assert assembler.feed(1, b"short", 0, 0) == ["short"]


def test_pending_texts_are_bounded() -> None:
    assembler = StatustextAssembler(max_pending=3)
    for sender in range(10):
        assembler.feed(sender, b"x" * 50, 1, 0)
    assert len(assembler._pending) == 3
