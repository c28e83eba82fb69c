"""The driver on simulated time (``sim_clock``) against the emulated drives, in lockstep as sam-sim runs it.

A stand-in for sam-sim's lockstep loop drives the clock: at each step it waits for the master's
SYNC of that period, advances the drives over the step and moves the clock on. The drives' bus
timers count the same simulated time. What must hold: one SYNC per period and never more; no
timeout runs while the clock stands still, whatever the wall time; the timeouts that do run
count simulated time; and the drives' motion is the same in every run, however late (in wall
time) the commands of each period arrive.
"""

from __future__ import annotations

import random
import threading
import time
import uuid

import can
import numpy as np
import pytest
from sam_winch_driver.config import DriverConfig
from sam_winch_driver.driver import WinchDriver
from sam_winch_driver.status import Mode
from sam_winch_driver.timing import SimClock

epos4 = pytest.importorskip('sam_sim.epos4')
pytestmark = pytest.mark.timeout(180)

DT = 0.002


class Lockstep:
    """Emulated drives + driver on one virtual channel, both on one simulated clock."""

    def __init__(self, **overrides: object) -> None:
        channel = f'sim-{uuid.uuid4().hex[:8]}'
        self.t = 0.0
        self.k = 0
        self.bank = epos4.Epos4Bank.open(interface='virtual', channel=channel, clock=lambda: self.t)
        cfg = DriverConfig.from_sam_config(**{'sync_period_s': DT, 'heartbeat_timeout_s': 0.3, **overrides})
        self.clock = SimClock(0.0)
        self.driver = WinchDriver(cfg, can.Bus(interface='virtual', channel=channel), own_bus=True,
                                  sim_clock=self.clock)
        self.rig = self.driver.rigging
        self.late: list[threading.Thread] = []

    def step(self, command: np.ndarray | None = None, *, jitter_s: float = 0.0, rng: random.Random | None = None) -> None:
        """One simulator step: wait for this period's SYNC, move the drives, advance the clock.

        ``command``: the lengths [m] the admittance answers this step with (stamped with its
        time), handed to the driver after a random wall-time delay up to ``jitter_s``.
        """
        assert self.bank.wait_for_syncs(self.k + 1, 5.0), f'no SYNC for step {self.k} (t = {self.t:.3f} s)'
        stamp = self.t
        self.bank.advance(DT)
        self.k += 1
        self.t = self.k * DT
        if command is not None and jitter_s == 0.0:
            self.driver.command(command, stamp=stamp)  # on time: before the clock moves on
        elif command is not None:
            delay = rng.uniform(0.0, jitter_s) if rng is not None else 0.0

            def send(lengths: np.ndarray = command, stamp: float = stamp, delay: float = delay) -> None:
                time.sleep(delay)
                self.driver.command(lengths, stamp=stamp)

            th = threading.Thread(target=send, daemon=True)
            th.start()
            self.late.append(th)
        self.clock.set(self.t)

    def run(self, n: int, **kw: object) -> None:
        for _ in range(n):
            self.step(**kw)  # type: ignore[arg-type]

    def close(self) -> None:
        for th in self.late:
            th.join(2.0)
        self.driver.stop()
        self.bank.close()


@pytest.fixture
def loop():  # type: ignore[no-untyped-def]
    rigs: list[Lockstep] = []

    def make(**overrides: object) -> Lockstep:
        r = Lockstep(**overrides)
        rigs.append(r)
        return r

    yield make
    for r in rigs:
        r.close()


def test_one_sync_per_period_of_the_simulated_clock(loop) -> None:  # type: ignore[no-untyped-def]
    r = loop()
    r.driver.start(enable=True)
    r.run(200)
    # the simulator is at step 200 and has not moved the clock past it: the driver has sent the
    # SYNCs of slots 0..200 and waits for the next slot, however long the wall clock runs
    assert r.bank.wait_for_syncs(201, 5.0)
    time.sleep(0.3)
    assert r.bank.sync_count() == 201
    assert r.driver.status().cycles == 201
    assert r.driver.mode is Mode.ENABLED
    assert r.driver.sim_tpdo_timeouts == 0


def test_a_paused_clock_times_nothing_out(loop) -> None:  # type: ignore[no-untyped-def]
    r = loop(heartbeat_period_s=0.05, heartbeat_timeout_s=0.1, command_timeout_s=0.05)
    r.driver.start(enable=True)
    r.run(50)
    assert r.driver.mode is Mode.ENABLED
    time.sleep(1.0)  # ten heartbeat timeouts of wall time, no simulated time
    r.run(50)
    st = r.driver.status()
    assert st.mode is Mode.ENABLED, st.message
    assert all(code == 0 for code in r.bank.error_codes())


def test_timeouts_count_simulated_time(loop) -> None:  # type: ignore[no-untyped-def]
    r = loop(heartbeat_timeout_s=0.2)
    r.driver.start(enable=True)
    r.run(20)
    r.bank.drives[1].stop_heartbeat()
    r.run(int(0.15 / DT))  # within the timeout of simulated time: no fault yet
    assert r.driver.mode is Mode.ENABLED
    r.run(int(0.2 / DT))
    st = r.driver.status()
    assert st.mode is Mode.FAULTED
    assert 'heartbeat lost' in st.message


def test_enable_takes_the_same_cycles_every_run(loop) -> None:  # type: ignore[no-untyped-def]
    enabled_at = []
    for _ in range(2):
        r = loop()
        r.driver.start(enable=True)
        while r.driver.mode is not Mode.ENABLED:
            r.step()
            assert r.k < 100, 'not enabled within 100 cycles'
        enabled_at.append(r.k)
    assert enabled_at[0] == enabled_at[1]


def test_motion_is_the_same_however_late_the_commands_come(loop) -> None:  # type: ignore[no-untyped-def]
    """A command per step, handed in up to 3 ms of wall time late: the same positions, bit for bit."""
    finals = []
    for seed in (1, 2):
        r = loop()
        rng = random.Random(seed)
        r.driver.start(enable=True)
        while r.driver.mode is not Mode.ENABLED:
            r.step()
        start = r.bank.cable_lengths()
        trace = []
        for i in range(300):
            goal = start + 0.01 * np.sin(np.pi * i / 300) * np.array([1.0, -0.5, 0.2])
            # the driver waits for each period's command once they come one per period: the
            # first ones on time (which cycle first sees a stream start is not ordered), then late
            r.step(goal, jitter_s=0.003 if i >= 5 else 0.0, rng=rng)
            trace.append(r.bank.positions().copy())
        finals.append(np.array(trace))
        assert r.driver.sim_command_timeouts == 0
        assert np.abs(r.bank.cable_lengths() - start).max() > 1e-3  # it did move
    np.testing.assert_array_equal(finals[0], finals[1])


def test_command_timeout_counts_simulated_time(loop) -> None:  # type: ignore[no-untyped-def]
    r = loop(command_timeout_s=0.05)
    r.driver.start(enable=True)
    while r.driver.mode is not Mode.ENABLED:
        r.step()
    goal = r.bank.cable_lengths() + 0.002
    for _ in range(10):
        r.step(goal)
    for th in r.late:
        th.join(2.0)
    time.sleep(0.3)  # wall time: the command is not stale on simulated time
    assert not r.driver.status().holding
    r.run(int(0.1 / DT))  # no commands for 0.1 s of simulated time
    assert r.driver.status().holding
    assert r.driver.sim_command_timeouts == 1  # the stream's end is noticed once, not at every cycle


def test_an_outage_is_recovered_automatically_in_simulated_time(loop) -> None:  # type: ignore[no-untyped-def]
    """A drive's heartbeat stops for 0.4 s of simulated time: the fault latches and the automatic
    recovery re-enables every drive, its waits counted in simulated time: at the same cycles in
    every run, give or take one (the lockstep cycle awaits the drives' TPDOs, not their heartbeats,
    so a heartbeat may be taken in a cycle later)."""
    marks = []
    for _ in range(2):
        r = loop(heartbeat_timeout_s=0.2)
        r.driver.start(enable=True)
        r.run(20)
        r.bank.drives[1].stop_heartbeat()
        while r.driver.mode is not Mode.FAULTED:
            r.step()
            assert r.k < 400, 'outage not detected'
        faulted = r.k
        r.run(int(0.2 / DT))
        r.bank.drives[1].resume_heartbeat()
        while r.driver.mode is not Mode.ENABLED:
            r.step()
            assert r.k < faulted + 1000, f'not recovered: {r.driver.status().message}'
        marks.append((faulted, r.k))
        assert r.driver.auto_recoveries == 1 and r.driver.sim_tpdo_timeouts == 0
    assert abs(marks[0][0] - marks[1][0]) <= 1 and abs(marks[0][1] - marks[1][1]) <= 1, marks


def test_a_drive_off_the_bus_costs_one_wait_and_recover_brings_it_back(loop) -> None:  # type: ignore[no-untyped-def]
    """A drive leaves the bus (a cut cable) on simulated time: the master's SYNCs go on (the lockstep
    counts them on the bus, not through the silent drive), the driver waits for its TPDO1 once,
    takes it for lost when its heartbeat stops, and ``recover()`` after it rejoined reboots it and
    re-enables every drive while the lockstep runs; the rebooted drive's TPDO2, on its own phase,
    costs no further wait."""
    r = loop(heartbeat_timeout_s=0.2)
    r.driver.start(enable=True)
    r.run(20)
    r.bank.drives[0].leave_bus()
    while r.driver.mode is not Mode.FAULTED:
        r.step()
        assert r.k < 400, 'the lost drive was not noticed'
    assert r.driver.sim_tpdo_timeouts == 1
    assert 'node 1' in r.driver.status().message
    r.bank.drives[0].rejoin_bus()
    done, errors = threading.Event(), []

    def recover() -> None:
        try:
            r.driver.recover()
        except Exception as exc:  # noqa: BLE001 - reported below
            errors.append(exc)
        finally:
            done.set()

    threading.Thread(target=recover, daemon=True).start()
    start = r.k
    while not done.is_set():
        r.step()
        assert r.k < start + 5000, 'recover() did not return'
    assert not errors, errors
    r.run(100)
    st = r.driver.status()
    assert st.mode is Mode.ENABLED, st.message
    assert all(code == 0 for code in r.bank.error_codes())
    assert r.driver.sim_tpdo_timeouts == 1
