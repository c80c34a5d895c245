"""MAVLink FTP as a vehicle without files answers it (`vehicle.ftp`), pure and through the
endpoint: every request gets an answer at once (a GCS then falls back without waiting for its
FTP timeout), replies are never answered, and the reply follows the FTP header layout."""

from __future__ import annotations

import struct

import pytest
from hypothesis import given
from hypothesis import strategies as st

from fleet_wire.ids import GCS_SYSTEM_ID
from fleet_wire.mavlink import mav
from tests.contract.test_endpoint import of_type
from tests.contract.test_mission_protocol import Rig, make_endpoint
from vehicle.ftp import (
    ERR_FILE_NOT_FOUND,
    ERR_UNKNOWN_COMMAND,
    OP_ACK,
    OP_NAK,
    PAYLOAD_SIZE,
    ftp_reply,
)

_HEADER = struct.Struct("<HBBBBBBI")


def _request(seq: int, session: int, opcode: int, data: bytes = b"") -> bytes:
    head = _HEADER.pack(seq, session, opcode, len(data), 0, 0, 0, 0)
    return (head + data).ljust(PAYLOAD_SIZE, b"\0")


@given(st.integers(0, 0xFFFF), st.integers(0, 255), st.integers(0, 127))
def test_every_request_gets_an_ack_or_a_nak_with_the_next_seq(
    seq: int, session: int, opcode: int
) -> None:
    reply = ftp_reply(_request(seq, session, opcode))
    assert reply is not None and len(reply) == PAYLOAD_SIZE
    r_seq, r_session, r_op, r_size, r_req, _, _, _ = _HEADER.unpack_from(reply)
    assert (r_seq, r_session, r_req) == ((seq + 1) & 0xFFFF, session, opcode)
    assert r_op in (OP_ACK, OP_NAK)
    if r_op == OP_NAK:
        assert r_size == 1 and reply[_HEADER.size] != 0  # one error code, never "none"


@pytest.mark.parametrize("opcode", [OP_ACK, OP_NAK])
def test_replies_are_not_answered(opcode: int) -> None:
    assert ftp_reply(_request(7, 0, opcode)) is None
    assert ftp_reply(b"\x01\x02") is None  # too short to be a request


def test_the_parameter_file_is_not_found_and_an_unknown_opcode_is_unknown() -> None:
    opened = ftp_reply(_request(3, 0, 4, b"@PARAM/param.pck\0"))  # OpenFileRO, as MAVProxy
    assert opened is not None and opened[3] == OP_NAK and opened[12] == ERR_FILE_NOT_FOUND
    unknown = ftp_reply(_request(3, 0, 99))
    assert unknown is not None and unknown[12] == ERR_UNKNOWN_COMMAND


def test_the_endpoint_answers_the_requester_at_once() -> None:
    endpoint, _ = make_endpoint()
    rig = Rig(endpoint)
    rig.step(0.0)
    payload = list(_request(41, 0, 4, b"@PARAM/param.pck\0"))
    rig.send(mav.MAVLink_file_transfer_protocol_message(0, 1, 1, payload))
    (reply,) = of_type(rig.step(0.1, tick=False), "FILE_TRANSFER_PROTOCOL")
    assert (reply.target_system, reply.target_network) == (GCS_SYSTEM_ID, 0)
    assert bytes(reply.payload)[:4] == struct.pack("<HBB", 42, 0, OP_NAK)
    other = list(_request(1, 0, 4))
    rig.send(mav.MAVLink_file_transfer_protocol_message(0, 9, 1, other))  # another vehicle's
    assert of_type(rig.step(0.2, tick=False), "FILE_TRANSFER_PROTOCOL") == []
