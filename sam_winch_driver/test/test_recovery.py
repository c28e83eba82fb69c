"""Recovery without a human, and where there must be none: the driver against the emulated EPOS4s.

The drives (``sam_sim.epos4``) run in a wall-clock thread on an in-process virtual bus, as in
``test_emulated.py``. What must hold:

- a master that died (its heartbeats stop, the drives fault with 0x8130) is replaced by one that
  resets that fault and enables, the targets at the measured positions (no length jump);
  a drive faulted for any other reason still needs ``recover()``;
- a communication outage (heartbeats and PDOs stop, both sides time out) ends in OPERATION
  ENABLED by itself once every drive answers again, at most ``auto_recover_max`` times per
  window, never after a following error;
- a dead bus is named as the bus (not three lost heartbeats), logged a few lines (no
  traceback), and a reopened bus brings the drives back.
"""

from __future__ import annotations

import logging
import re
import time
import uuid
from collections.abc import Callable, Iterator

import can
import numpy as np
import pytest
from sam_winch_driver.config import DriverConfig
from sam_winch_driver.driver import WinchDriver
from sam_winch_driver.errors import DriverStateError
from sam_winch_driver.status import Mode

epos4 = pytest.importorskip('sam_sim.epos4')
pytestmark = pytest.mark.timeout(120)

OE = 'OPERATION_ENABLED'


class Bench:
    """Emulated drives on one virtual channel, and a driver (``new_driver``) that can be replaced."""

    def __init__(self) -> None:
        self.channel = f'rec-{uuid.uuid4().hex[:8]}'
        self.bank = epos4.Epos4Bank.open(interface='virtual', channel=self.channel, initial_lengths=[0.83] * 3)
        self.bank.start_realtime(1e-3)
        self.driver: WinchDriver | None = None

    def new_driver(self, bus: can.BusABC | None = None, **overrides: object) -> WinchDriver:
        cfg = DriverConfig.from_sam_config(**{'max_rate': 0.05, **overrides})
        self.driver = WinchDriver(cfg, bus if bus is not None else can.Bus(interface='virtual', channel=self.channel),
                                  own_bus=True)
        return self.driver

    def states(self) -> list[str]:
        return [d.state.name for d in self.bank.drives]

    def until(self, cond: Callable[[], object], timeout: float, what: str) -> None:
        end = time.monotonic() + timeout
        while not cond():
            if time.monotonic() > end:
                st = self.driver.status() if self.driver is not None else None
                raise AssertionError(f'{what}: not within {timeout} s; drives {self.states()}, errors '
                                     f'{[hex(c) for c in self.bank.error_codes()]}, mode '
                                     f'{st.mode.value if st else None}, status {st.message if st else None!r}')
            time.sleep(0.005)

    def move(self, delta: float) -> np.ndarray:
        """Stream a goal ``delta`` [m] from where the cables are until it is reached; the goal."""
        goal = self.bank.cable_lengths() + delta
        expect = self.driver.rigging.lengths_to_increments(goal)

        def reached() -> bool:
            self.driver.command(goal)
            return np.abs(self.bank.positions() - expect).max() <= 1

        self.until(reached, 5.0, 'goal reached')
        return goal

    def crash(self) -> None:
        """The master dies: its cycle and heartbeats stop, the drives are not released (as kill -9)."""
        self.driver._teardown()
        self.driver = None

    def close(self) -> None:
        if self.driver is not None:
            self.driver.stop()
        self.bank.close()


@pytest.fixture
def bench() -> Iterator[Bench]:
    b = Bench()
    try:
        yield b
    finally:
        b.close()


def test_a_restarted_master_resets_the_heartbeat_fault_and_enables_without_a_jump(bench: Bench) -> None:
    d = bench.new_driver()
    d.start(enable=True)
    bench.move(0.004)
    bench.crash()
    bench.until(lambda: bench.states() == ['FAULT'] * 3 and bench.bank.error_codes() == [0x8130] * 3, 3,
                'the drives fault on the missing master heartbeat')
    before = bench.bank.positions()
    d = bench.new_driver()
    d.start()
    st = d.status()
    assert d.mode is Mode.DISABLED and not any(s.fault for s in st.drives)
    assert 'winch_1 in FAULT from before this master started (CAN heartbeat / life guard error, 0x8130)' in st.message
    d.enable()
    st = d.status()
    assert st.enabled and bench.states() == [OE] * 3 and bench.bank.error_codes() == [0] * 3
    assert [s.position_target for s in st.drives] == before.tolist()  # the targets start at the measured positions
    assert np.abs(bench.bank.positions() - before).max() <= 1
    bench.move(-0.004)  # and it follows commands


def test_a_restarted_master_does_not_reset_a_following_error(bench: Bench) -> None:
    d = bench.new_driver()
    d.start(enable=True)
    bench.bank[2].inject_following_error()
    bench.until(lambda: d.mode is Mode.FAULTED, 3, 'following error latched')
    bench.crash()
    bench.until(lambda: bench.bank.error_codes() == [0x8130, 0x8611, 0x8130], 3, 'the others fault on the heartbeat')
    d = bench.new_driver()
    d.start()
    bench.until(lambda: d.mode is Mode.FAULTED, 2, 'the following error latched by the new master')
    assert 'winch_2 (node 2): FAULT: following error' in d.status().message
    with pytest.raises(DriverStateError, match='recover'):
        d.enable()
    d.recover()
    assert d.status().enabled and bench.states() == [OE] * 3


def test_a_restarted_master_does_not_reset_a_heartbeat_fault_with_a_later_error(bench: Bench) -> None:
    """0x603F keeps the first fault (0x8130); an overcurrent raised while in FAULT shows only in
    the error history (0x1003:01): not the heartbeat fault alone, so it waits for recover()."""
    d = bench.new_driver()
    d.start(enable=True)
    bench.crash()
    bench.until(lambda: bench.bank.error_codes() == [0x8130] * 3, 3, 'the drives fault on the missing heartbeat')
    bench.bank[3].inject_overcurrent()
    d = bench.new_driver()
    d.start()
    bench.until(lambda: d.mode is Mode.FAULTED, 2, 'winch_3 latched')
    st = d.status()
    assert [s.fault != '' for s in st.drives] == [False, False, True], st.message
    with pytest.raises(DriverStateError, match='recover'):
        d.enable()
    d.recover()
    assert d.status().enabled and bench.states() == [OE] * 3


def test_a_communication_outage_is_recovered_automatically(bench: Bench, caplog: pytest.LogCaptureFixture) -> None:
    """Every drive off the bus for 1 s (a stalled process, a loose connector): both sides time out,
    the drives fault with 0x8130; once they answer again the driver resets and re-enables them."""
    d = bench.new_driver()
    d.start(enable=True)
    bench.move(0.003)
    before = bench.bank.positions()
    for drive in bench.bank:
        drive.leave_bus()
    bench.until(lambda: d.mode is Mode.FAULTED, 2, 'outage detected')
    assert 'heartbeat lost' in d.status().message
    bench.until(lambda: bench.states() == ['FAULT'] * 3, 2, 'the drives fault on the missing master heartbeat')
    time.sleep(0.6)  # the outage itself lasts (not a wait for a condition)
    back = time.monotonic()
    for drive in bench.bank:
        drive.rejoin_bus()
    bench.until(lambda: d.mode is Mode.ENABLED and bench.states() == [OE] * 3, 3, 'automatic recovery')
    took = time.monotonic() - back
    assert took < 1.0, took
    assert d.auto_recoveries == 1
    assert np.abs(bench.bank.positions() - before).max() <= 1  # no jump: stopped and re-enabled where they were
    assert [s.position_target for s in d.status().drives] == bench.bank.positions().tolist()
    lines = [r for r in caplog.records if 'automatic recovery' in r.getMessage()]
    assert len(lines) == 1 and lines[0].levelno == logging.WARNING
    bench.move(-0.003)


def test_no_automatic_recovery_after_a_following_error(bench: Bench, caplog: pytest.LogCaptureFixture) -> None:
    d = bench.new_driver()
    d.start(enable=True)
    bench.bank[1].inject_following_error()
    bench.until(lambda: d.mode is Mode.FAULTED, 2, 'following error latched')
    n = d.status().cycles
    bench.until(lambda: d.status().cycles > n + 1000, 5, 'a second of cycles')  # every drive answers meanwhile
    assert d.mode is Mode.FAULTED and d.auto_recoveries == 0
    lines = [r.getMessage() for r in caplog.records if 'no automatic recovery' in r.getMessage()]
    assert lines == [('no automatic recovery: winch_1: FAULT: following error (EMCY 0x8611) (not a communication '
                      'fault); call recover')]
    d.recover()
    assert d.status().enabled


def test_automatic_recoveries_are_limited_per_window(bench: Bench, caplog: pytest.LogCaptureFixture) -> None:
    d = bench.new_driver(auto_recover_max=1)
    d.start(enable=True)
    for k in range(2):
        for drive in bench.bank:
            drive.stop_heartbeat()  # heartbeats only: the master times out, the drives quick-stop
        bench.until(lambda: d.mode is Mode.FAULTED, 2, f'outage {k} detected')
        for drive in bench.bank:
            drive.resume_heartbeat()
        if k == 0:
            bench.until(lambda: d.mode is Mode.ENABLED, 3, 'first automatic recovery')
    n = d.status().cycles
    bench.until(lambda: d.status().cycles > n + 1000, 5, 'a second of cycles')
    assert d.mode is Mode.FAULTED and d.auto_recoveries == 1
    lines = [r.getMessage() for r in caplog.records if 'no automatic recovery' in r.getMessage()]
    assert len(lines) == 1 and '1 automatic recoveries within auto_recover_window_s (60 s)' in lines[0], lines
    d.recover()
    assert d.status().enabled


@pytest.mark.parametrize('how', ['auto_recover_max=0', 'disable while faulted'])
def test_automatic_recovery_off_waits_for_recover(bench: Bench, how: str) -> None:
    d = bench.new_driver(auto_recover_max=0 if how == 'auto_recover_max=0' else 3)
    d.start(enable=True)
    for drive in bench.bank:
        drive.stop_heartbeat()
    bench.until(lambda: d.mode is Mode.FAULTED, 2, 'outage detected')
    if how == 'disable while faulted':
        d.disable()
    for drive in bench.bank:
        drive.resume_heartbeat()
    n = d.status().cycles
    bench.until(lambda: d.status().cycles > n + 1000, 5, 'a second of cycles')
    assert d.mode is Mode.FAULTED and d.auto_recoveries == 0


class DeadableBus(can.BusABC):
    """A virtual bus whose transport can die: every send and receive then raises BrokenPipeError,
    as python-can-remote's does once sam-can-hub is gone."""

    def __init__(self, channel: str) -> None:
        self.inner = can.Bus(interface='virtual', channel=channel)
        self.dead = False
        super().__init__(channel=channel)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.dead:
            raise BrokenPipeError(32, 'Broken pipe')
        self.inner.send(msg, timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self.dead:
            raise BrokenPipeError(32, 'Broken pipe')
        return self.inner.recv(timeout), False

    def shutdown(self) -> None:
        self.inner.shutdown()
        super().shutdown()


def test_a_dead_bus_is_named_logged_in_a_few_lines_and_a_reopened_bus_recovers(
        bench: Bench, caplog: pytest.LogCaptureFixture) -> None:
    bus = DeadableBus(bench.channel)
    d = bench.new_driver(bus)
    d.start(enable=True)
    hub_back = [False]
    reopened: list[can.BusABC] = []

    def reopen() -> can.BusABC:
        if not hub_back[0]:
            raise ConnectionRefusedError(111, 'Connection refused')
        reopened.append(can.Bus(interface='virtual', channel=bench.channel))
        return reopened[-1]

    d.reopen_bus = reopen
    caplog.clear()
    bus.dead = True
    bench.until(lambda: d.mode is Mode.FAULTED, 1, 'bus down detected')
    st = d.status()
    assert re.match(r'CAN bus down \((send|receive) failed: BrokenPipeError: \[Errno 32\] Broken pipe\): no drive is '
                    'reachable', st.message), st.message
    assert 'heartbeat lost' not in st.message and d.bus_error
    assert [s.fault for s in st.drives] == ['unreachable: the CAN bus is down'] * 3
    bench.until(lambda: bench.states() == ['FAULT'] * 3, 2, 'the drives stop by themselves')
    n = d.bus_errors
    bench.until(lambda: d.bus_errors > n + 500, 5, 'failures go on')  # sends every cycle, receives every poll
    records = [r for r in caplog.records if r.name.startswith('sam_winch_driver')]
    assert all(r.exc_info is None for r in records)  # no traceback
    # the first failure, the bus down, the winches stopped, one line per LOG_THROTTLE_S after (5 s)
    lines = [r.getMessage() for r in records]
    assert len(lines) <= 5, lines
    assert sum(line.startswith('CAN bus down: ') for line in lines) == 1, lines
    hub_back[0] = True  # the transport's peer is back: the next reopen succeeds
    bench.until(lambda: reopened and not d.bus_error, 3, 'bus reopened and up')
    bench.until(lambda: d.mode is Mode.ENABLED and bench.states() == [OE] * 3, 3, 'automatic recovery after the bus')
    assert d.auto_recoveries == 1
    bench.move(0.002)
