"""The ground station's pacing (`FleetLink._pace`, the real code) against the world's clock
(`sim.world.clock.LockstepClock`, the real state machine), in a seeded discrete-event model.

Three actors interleave at random, as threads and processes do on a loaded machine:

- the world ticks whenever its clock lets it (the one participant reports at once), and
  the link hears each tick at once (`_world_step`: its zenoh callback);
- the link's feeder reads the ticks in order, later (its queue), and after each one runs
  the link's own `_pause_if_due` and `_pace`;
- the procedure's main thread sends its commands (pause(k2) + START after the common
  start; at the pause notice for k2, after a random delay, the landing then START; after a
  fault, after a random delay, its own pause at the step it sees, then HOLD once paused).

The link's publishers are replaced by the world's clock inputs (a PauseRequest is
`request_pause`, a StartRequest `start`, a PaceLimit `limit_pace`), so nothing but the
interleaving is modelled. With the pacing by pauses of the code before (a29f16b^: the link
paused the world itself and reopened it with pause(k2) + START), the same model lost the
gate at k2 in 3-6 of 300 seeds and let the world tick on after a fault's pause in 131-152
of 300 (up to 22 steps, 2.2 s: the 1.3 s late hold once seen in a loaded suite); here both
must be 0.
"""

from __future__ import annotations

import random

import pytest

from fleet_wire.bus import PACE_KEY, PAUSE_KEY, START_KEY
from fleet_wire.clock import PaceLimit, PauseRequest
from ground_station.fleet.link import FleetLink
from ground_station.fleet.supervision import SupervisionWindow, Supervisor
from sim.world.clock import ClockConfig, LockstepClock

pytestmark = pytest.mark.contract

K1 = 10
"""The gate at the common start (step)."""
SEEDS = range(200)


class _Model:
    """One seeded run: the world's clock, the link, the feeder's queue of ticks."""

    def __init__(self, seed: int, p_world: float, k2: int) -> None:
        self.rng = random.Random(seed)
        self.p_world = p_world
        self.k2 = k2
        self.world = LockstepClock(ClockConfig(participants=("v",), period_s=0.1))
        self.world.on_joined("v")
        link = FleetLink([1], "tcp/127.0.0.1:9")  # never opened: no session, no MAVSDK
        link._publishers = {k: _ClockInput(self.world, k) for k in (START_KEY, PAUSE_KEY, PACE_KEY)}
        self.link = link
        self.sup = Supervisor([1], 1.0)
        link.state.supervisor = self.sup
        self.queue: list[bytes] = []

    def world_step(self) -> None:
        tick = self.world.next_tick(0.0)
        if tick is None:
            return
        if not (tick.paused or tick.stop):
            self.world.on_done("v", tick.step)
            self.link._world_step = max(self.link._world_step, tick.step)
        self.queue.append(tick.encode())

    def feed_one(self, fault: bool = False) -> bool:
        """The feeder reads one tick (True if there was one); `fault`: it confirms one."""
        if not self.queue:
            return False
        state = self.link.state
        state.on_tick_payload(self.queue.pop(0), 0.0)
        self.sup.on_heard(1, state.now_s(0.0))
        if fault:
            state.fault_pause_due = True
        self.link._pause_if_due()
        self.link._pace()
        return True

    def interleave(self) -> None:
        if self.rng.random() < self.p_world:
            self.world_step()
        else:
            self.feed_one()

    def start_mission(self) -> None:
        """Climb to the gate at k1, then the common start: supervision on, pause(k2), START."""
        state = self.link.state
        self.world.request_pause(K1)
        self.world.start(0.0)
        while not (state.clock is not None and state.clock.paused and state.clock.step == K1):
            self.world_step()
            self.feed_one()
        self.sup.start(SupervisionWindow(state.now_s(0.0), 1e9), state.now_s(0.0))
        state.pause_on_fault = True
        state.gate_pause_step = self.k2

    def stop_supervising(self) -> None:
        """`sync_supervision` once the procedure leaves the supervised phases."""
        self.sup.stop()
        self.link.state.pause_on_fault = False
        self.link._pace()


class _ClockInput:
    """A link publisher that is the world's clock input for its key."""

    def __init__(self, world: LockstepClock, key: str) -> None:
        self.world = world
        self.key = key

    def put(self, data: bytes) -> None:
        if self.key == START_KEY:
            self.world.start(0.0)
        elif self.key == PAUSE_KEY:
            self.world.request_pause(PauseRequest.decode(data).step)
        else:
            self.world.limit_pace(PaceLimit.decode(data).step)


def _gate_at_k2_holds(seed: int, p_world: float) -> bool:
    """True if the world paused at k2 and ticked nothing past it until the landing's START."""
    m = _Model(seed, p_world, k2=80)
    m.start_mission()
    link, world = m.link, m.world
    pending = ["pause", "start"]
    land_in: int | None = None
    for _ in range(100_000):
        if pending and m.rng.random() < 0.15:  # the main thread's next command
            what = pending.pop(0)
            if what == "pause":
                link.publish_pause(m.k2)
            elif what == "start":
                link.publish_start()
            else:  # the landing commands are sent: only now may the world go on
                m.stop_supervising()
                return world.step == m.k2
            continue
        m.interleave()
        if world.step > m.k2:
            return False
        c = link.state.clock
        if land_in is None and not pending and c is not None and c.paused and c.step == m.k2:
            land_in = m.rng.randint(1, 40)  # sending LAND to every vehicle takes a while
        if land_in is not None:
            land_in -= 1
            if land_in == 0:
                pending = ["land"]
    return False


def _steps_after_fault(seed: int, p_world: float) -> int:
    """Steps the world ticked after the fault closed the gate, until the procedure saw the
    clock paused for its hold."""
    m = _Model(seed, p_world, k2=400)
    m.start_mission()
    link, world = m.link, m.world
    link.publish_pause(m.k2)
    link.publish_start()
    fault_at = m.rng.randint(K1 + 20, K1 + 200)
    fault_step: int | None = None
    notice_in: int | None = None
    synced = False
    for _ in range(200_000):
        if m.rng.random() < p_world:
            m.world_step()
        else:
            c = link.state.clock
            due = fault_step is None and c is not None and c.step >= fault_at
            if m.feed_one(fault=due) and due:
                fault_step = world.step
                notice_in = m.rng.randint(1, 30)
        if notice_in is not None and not synced:
            notice_in -= 1
            if notice_in <= 0:  # the procedure notices: supervision off, its own pause
                m.stop_supervising()
                clock = link.state.clock
                assert clock is not None
                link.publish_pause(clock.step)
                synced = True
        c = link.state.clock
        if synced and c is not None and c.paused and not m.queue:
            assert fault_step is not None
            return world.step - fault_step
        if world.step >= m.k2:
            break
    pytest.fail(f"seed {seed}: the world never held for the hold (step {world.step})")


@pytest.mark.parametrize("p_world", [0.6, 0.7])
def test_pacing_never_costs_the_landing_gate(p_world: float) -> None:
    lost = [s for s in SEEDS if not _gate_at_k2_holds(s, p_world)]
    assert lost == [], f"the gate at k2 was lost in seeds {lost}"


@pytest.mark.slow
@pytest.mark.parametrize("p_world", [0.6, 0.7])
def test_pacing_never_reopens_a_fault_pause(p_world: float) -> None:
    late = {s: n for s in SEEDS if (n := _steps_after_fault(s, p_world)) > 0}
    assert late == {}, f"the world ticked on after the fault's pause: {late}"


def test_the_model_lets_the_feeder_lag() -> None:
    """The model exercises the pacing: the feeder falls behind until the limit holds the
    world (else the tests above could not fail), and never by more than max_lag_steps."""
    m = _Model(0, 0.7, k2=400)
    m.start_mission()
    m.link.publish_pause(m.k2)
    m.link.publish_start()
    for _ in range(5000):
        m.interleave()
    assert m.world.pace_waits > 50 and m.world.step > K1 + 100
    assert 0 < m.link.max_lag_seen_steps <= m.link.max_lag_steps
