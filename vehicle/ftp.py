"""MAVLink FTP (FILE_TRANSFER_PROTOCOL) as a vehicle without a file system answers it.

PX4 serves files over MAVLink FTP (its parameter file `@PARAM/param.pck`, logs, the component
metadata); a ground station tries FTP first and falls back to the plain protocols (MAVProxy
fetches parameters with PARAM_REQUEST_LIST, QGroundControl reads metadata elsewhere) once the
vehicle says no. This vehicle has no files, and it says so at once: a request that names a
file or a directory is NAKed with FileNotFound, one that needs an open session with
InvalidSession, one that would create something with FileProtected, and session resets are
ACKed (there is nothing to reset). Without an answer a GCS waits for its FTP timeout (seconds)
before the fallback. AUTOPILOT_VERSION does not claim MAV_PROTOCOL_CAPABILITY_FTP.

The payload (251 bytes, little-endian; the MAVLink FTP specification): seq_number u16,
session u8, opcode u8, size u8, req_opcode u8, burst_complete u8, padding u8, offset u32,
data[239]. A reply carries seq_number + 1, the request's session, opcode ACK (128) or NAK
(129), req_opcode = the request's opcode, and for a NAK size 1 and data[0] = the error code.
"""

from __future__ import annotations

import struct

PAYLOAD_SIZE = 251
_HEADER = struct.Struct("<HBBBBBBI")  # seq, session, opcode, size, req_opcode, burst, pad, offset

OP_NONE = 0
OP_TERMINATE_SESSION = 1
OP_RESET_SESSIONS = 2
OP_ACK = 128
OP_NAK = 129

ERR_INVALID_SESSION = 4
ERR_UNKNOWN_COMMAND = 7
ERR_FILE_PROTECTED = 9
ERR_FILE_NOT_FOUND = 10

_ACKED = frozenset({OP_NONE, OP_TERMINATE_SESSION, OP_RESET_SESSIONS})
_NAK_ERROR: dict[int, int] = {
    3: ERR_FILE_NOT_FOUND,  # ListDirectory
    4: ERR_FILE_NOT_FOUND,  # OpenFileRO
    5: ERR_INVALID_SESSION,  # ReadFile
    6: ERR_FILE_PROTECTED,  # CreateFile
    7: ERR_INVALID_SESSION,  # WriteFile
    8: ERR_FILE_NOT_FOUND,  # RemoveFile
    9: ERR_FILE_PROTECTED,  # CreateDirectory
    10: ERR_FILE_NOT_FOUND,  # RemoveDirectory
    11: ERR_FILE_PROTECTED,  # OpenFileWO
    12: ERR_FILE_NOT_FOUND,  # TruncateFile
    13: ERR_FILE_NOT_FOUND,  # Rename
    14: ERR_FILE_NOT_FOUND,  # CalcFileCRC32
    15: ERR_INVALID_SESSION,  # BurstReadFile
    16: ERR_FILE_NOT_FOUND,  # ListDirectoryWithTime (MAVLink FTP extension)
}


def ftp_reply(request: bytes) -> bytes | None:
    """The reply payload (251 bytes) to one request payload; None for what is not a request
    (a short payload, or an ACK/NAK: replies are never answered)."""
    if len(request) < _HEADER.size:
        return None
    seq, session, opcode, _size, _req, _burst, _pad, _offset = _HEADER.unpack_from(request)
    if opcode in (OP_ACK, OP_NAK):
        return None
    if opcode in _ACKED:
        reply = _HEADER.pack((seq + 1) & 0xFFFF, session, OP_ACK, 0, opcode, 0, 0, 0)
    else:
        error = _NAK_ERROR.get(opcode, ERR_UNKNOWN_COMMAND)
        reply = _HEADER.pack((seq + 1) & 0xFFFF, session, OP_NAK, 1, opcode, 0, 0, 0)
        reply += bytes((error,))
    return reply + bytes(PAYLOAD_SIZE - len(reply))
