"""Reading a secret from a file only its owner may read (mode 0600, as ssh does for keys).

The fleet's signing key (`fleet_wire.signing.read_key_file`) and given bus credentials
(`fleet_wire.bus_access.read_password_file`) both live in such files; a file that is missing,
not a regular file, or readable or writable by anyone but its owner is refused with one line
naming the file (never its content).
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

from fleet_wire.errors import FleetWireError


class PrivateFileError(FleetWireError):
    """A secret's file that cannot be used (the message names the file and why)."""


def read_private_file(path: Path, max_bytes: int) -> bytes:
    """At most `max_bytes` bytes of `path`, a regular file of mode 0600 (or stricter)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError as exc:
        raise PrivateFileError(f"cannot open {str(path)!r}: {exc.strerror}") from None
    try:
        mode = os.fstat(fd).st_mode
        if not stat.S_ISREG(mode):
            raise PrivateFileError(f"{str(path)!r} is not a regular file")
        if mode & 0o077:
            raise PrivateFileError(
                f"{str(path)!r} has mode {stat.S_IMODE(mode):04o}, must be 0600 "
                "(readable by its owner only)"
            )
        return os.read(fd, max_bytes)
    finally:
        os.close(fd)
