"""A lossy radio link between the ground station and the fleet, for testing MAVLink's own
recovery (`ground_station fly --link-loss P`, `sim run --link-loss P`).

The bus itself is reliable (zenoh over TCP): a real telemetry radio is not. With a loss
configured, the ground station's link adapter (`ground_station.fleet.link.FleetLink`) passes
every MAVLink frame, in each direction separately, through a `LossyChannel` before it reaches
MAVSDK (downlink) or the bus (uplink): below MAVSDK and the vehicles' endpoints, so that only
their own retries (mission protocol re-requests, command retransmissions, heartbeats) can
recover what is lost. Per frame, independently:

- it is dropped with probability `loss`;
- otherwise, with probability `reorder`, held back and sent after the next frame that passes
  (a frame held when no other follows goes out by the end of the next call: never for ever);
- a frame that passes is duplicated with probability `duplicate` (sent twice in a row).

Seeded (`seed`, and a per-direction stream number), so a run's losses can be replayed. The
counts (`LossCounts`) go into ground_station.json.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, field
from typing import Generic, TypeVar

from ground_station.errors import GroundStationError

__all__ = ["LinkLossConfig", "LinkLossError", "LossCounts", "LossyChannel"]

T = TypeVar("T")


class LinkLossError(GroundStationError, ValueError):
    """A link-loss setting out of range."""


@dataclass(frozen=True)
class LinkLossConfig:
    """Probabilities (0..1, per frame, per direction) and the seed of a lossy link."""

    loss: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("loss", "duplicate", "reorder"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0.0 <= value < 1.0):
                raise LinkLossError(f"link {name}: must be 0 <= p < 1, got {value!r}")

    @property
    def active(self) -> bool:
        """Whether frames are touched at all."""
        return self.loss > 0.0 or self.duplicate > 0.0 or self.reorder > 0.0


@dataclass
class LossCounts:
    """Frames of one direction: offered, dropped, duplicated, reordered, delivered."""

    offered: int = 0
    dropped: int = 0
    duplicated: int = 0
    reordered: int = 0
    delivered: int = 0

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


@dataclass
class LossyChannel(Generic[T]):
    """One direction of the link: `pass_frames(items)` returns what gets through, in the
    order it arrives (items are frames, or frames with what the caller knows of them)."""

    config: LinkLossConfig
    stream: int = 0
    counts: LossCounts = field(default_factory=LossCounts)
    _held: list[T] = field(default_factory=list)
    _rng: random.Random = field(init=False)

    def __post_init__(self) -> None:
        self._rng = random.Random(self.config.seed * 1_000_003 + self.stream)

    def pass_frames(self, items: list[T]) -> list[T]:
        config = self.config
        counts = self.counts
        if not config.active:
            counts.offered += len(items)
            counts.delivered += len(items)
            return items
        rng = self._rng
        out: list[T] = []
        pending = self._held  # held back: out after the next frame that passes
        stale = len(pending)  # held since the last call: out by the end of this one
        for item in items:
            counts.offered += 1
            if rng.random() < config.loss:
                counts.dropped += 1
                continue
            if rng.random() < config.reorder:
                counts.reordered += 1
                pending.append(item)
                continue
            out.append(item)
            if rng.random() < config.duplicate:
                counts.duplicated += 1
                out.append(item)
            if pending:
                out.extend(pending)
                pending.clear()
                stale = 0
        if stale:  # nothing passed after them in two calls: send them now, never hold for ever
            out.extend(pending[:stale])
            del pending[:stale]
        counts.delivered += len(out)
        return out
