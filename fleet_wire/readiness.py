"""Ready lines: how a process tells the one that started it that it is ready.

A child process (the world, the recorder, the view, the bridge, the fuzzer, a vehicle host)
prints exactly one ready line on stdout, flushed, once it can do its job (listening,
subscribed); the launcher (`sim.run.launcher`) and the tests wait for that line, never for a
time, and read it with `parse_ready_line`. One line, in one of two shapes:

- text, `<role> ready: <detail>` (or `<role> ready`): the role a name (letters, digits,
  `_ . -`; first a letter or digit), the detail free text for people, one line, not empty:
  `world ready: listening on tcp/127.0.0.1:7447`, `record ready: ...`, `view ready: ...`,
  `bridge ready: ...`, `fuzz ready: ...`;
- JSON, `{"ready": "<role>", "<field>": <value>, ...}`: one JSON object whose first key is
  `ready`, its value the role, the other keys fields for programs: a vehicle host's
  `{"ready": "vehicles-1-9", "sysids": [1, 2, 3, 4, 5, 6, 7, 8, 9]}` (its role is its
  lockstep participant name).

`ready_line(role, detail)` writes the text shape, `ready_line(role, **fields)` the JSON one;
`parse_ready_line` reads both back (`Ready`) and raises ReadyLineError for anything else,
`ready_role(line)` is the non-raising form the launcher applies to every line it reads.
Both the children and the launcher use this module, so the two sides cannot drift apart;
it lives in fleet_wire because the vehicle host (which must not import sim) writes one.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from typing import Any

from fleet_wire.errors import FleetWireError

READY_WORD = "ready"
_ROLE = r"[A-Za-z0-9][A-Za-z0-9_.-]*"
_ROLE_RE = re.compile(rf"^{_ROLE}$")
_TEXT_RE = re.compile(rf"^({_ROLE}) {READY_WORD}(?:: (.*))?$")


class ReadyLineError(FleetWireError):
    """A ready line (or the arguments of one) that does not follow the protocol."""


@dataclass(frozen=True)
class Ready:
    """A parsed ready line: the role, the text shape's detail, the JSON shape's fields."""

    role: str
    detail: str | None = None
    fields: dict[str, Any] = field(default_factory=dict)


def _check_role(role: object) -> str:
    if not isinstance(role, str) or not _ROLE_RE.match(role):
        raise ReadyLineError(f"role: expected a name of letters, digits, _ . - (got {role!r})")
    return role


def _check_detail(detail: str) -> str:
    if not detail.strip() or "\n" in detail or "\r" in detail or detail != detail.strip():
        raise ReadyLineError(f"detail: expected one line of text, not blank (got {detail!r})")
    return detail


def ready_line(role: str, detail: str | None = None, /, **fields: Any) -> str:
    """The ready line of `role`: text with a detail (or neither), JSON with fields."""
    _check_role(role)
    if detail is not None and fields:
        raise ReadyLineError(f"{role}: a ready line has a detail or fields, not both")
    if fields:
        if READY_WORD in fields:
            raise ReadyLineError(f"fields: {READY_WORD!r} is the role's key (got {fields!r})")
        try:
            return json.dumps({READY_WORD: role, **fields})
        except (TypeError, ValueError) as exc:
            raise ReadyLineError(f"fields: not JSON ({exc}) (got {fields!r})") from None
    if detail is None:
        return f"{role} {READY_WORD}"
    return f"{role} {READY_WORD}: {_check_detail(detail)}"


def parse_ready_line(line: str) -> Ready:
    """The role, detail and fields of a ready line (its line end may be there);
    ReadyLineError if it is not one."""
    text = line.removesuffix("\n").removesuffix("\r")
    if text.startswith("{"):
        try:
            doc = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ReadyLineError(f"ready line: not JSON ({exc.msg}) (got {line!r})") from None
        if not isinstance(doc, dict) or next(iter(doc), None) != READY_WORD or "\n" in text:
            raise ReadyLineError(f'ready line: expected {{"ready": role, ...}} (got {line!r})')
        role = _check_role(doc.pop(READY_WORD))
        return Ready(role, None, doc)
    match = _TEXT_RE.match(text)
    if match is None:
        raise ReadyLineError(f"ready line: expected '<role> {READY_WORD}: <detail>' (got {line!r})")
    role, detail = match.group(1), match.group(2)
    if detail is not None:
        try:
            _check_detail(detail)
        except ReadyLineError:
            raise ReadyLineError(f"ready line: blank detail (got {line!r})") from None
    return Ready(role, detail)


def ready_role(line: str) -> str | None:
    """The role of a ready line; None for any other line (malformed ones included)."""
    try:
        return parse_ready_line(line).role
    except ReadyLineError:
        return None
