"""Joystick core: js_event decoding, joy conventions, timing, and the device reader on fake devices."""

from __future__ import annotations

import errno
import itertools
import os
import struct
import sys
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest
from sam_node.testing import wait_for
from sam_wbc.joy import (
    JS_EVENT_AXIS,
    JS_EVENT_BUTTON,
    JS_EVENT_INIT,
    DeviceUnavailable,
    JoyConfig,
    JoySample,
    JoyState,
    JoystickReader,
    JsEvent,
    ReaderStatus,
    axis_to_ros,
    decode_events,
    events_bytes,
)
from sam_wbc.teleop import ParameterError

B, A, INIT = JS_EVENT_BUTTON, JS_EVENT_AXIS, JS_EVENT_INIT


def init_burst(n_axes: int = 3, n_buttons: int = 2, axis_value: int = 0) -> list[JsEvent]:
    """What the kernel sends right after open(): one INIT event per button and axis."""
    return ([JsEvent(1000, 0, B | INIT, i) for i in range(n_buttons)]
            + [JsEvent(1000, axis_value, A | INIT, i) for i in range(n_axes)])


# -- decoding -----------------------------------------------------------------------------------


def test_js_event_layout_is_the_kernels() -> None:
    # struct js_event { __u32 time; __s16 value; __u8 type; __u8 number; } in host byte order
    raw = JsEvent(0x01020304, -2, A | INIT, 7).pack()
    assert len(raw) == 8
    assert raw == struct.pack('=IhBB', 0x01020304, -2, 0x82, 7)
    if sys.byteorder == 'little':
        assert raw == bytes([0x04, 0x03, 0x02, 0x01, 0xFE, 0xFF, 0x82, 0x07])


def test_decode_keeps_partial_records_for_the_next_read() -> None:
    events = [JsEvent(5, 100, A, 0), JsEvent(6, 1, B, 3), JsEvent(7, -32768, A | INIT, 1)]
    data = events_bytes(events)
    got, rest = decode_events(data[:13])
    assert got == events[:1] and rest == data[8:13]
    got2, rest2 = decode_events(rest + data[13:])
    assert got2 == events[1:] and rest2 == b''
    assert got2[1].is_init and not got2[0].is_init


# -- axis conventions -----------------------------------------------------------------------------


def test_axes_are_flipped_and_span_minus_one_to_one() -> None:
    assert axis_to_ros(0, 0.0) == 0.0
    assert axis_to_ros(32767, 0.0) == -1.0  # kernel +: stick down/right -> ROS -1
    assert axis_to_ros(-32767, 0.0) == 1.0
    assert axis_to_ros(-32768, 0.0) == 1.0  # the asymmetric extreme is folded in
    assert axis_to_ros(16384, 0.0) == pytest.approx(-16384 / 32767)


@pytest.mark.parametrize('deadzone', [0.05, 0.2, 0.5])
def test_deadzone_zeroes_the_centre_and_rescales_the_rest(deadzone: float) -> None:
    edge = int(32767 * deadzone)
    for v in (-edge, -1, 0, 1, edge):
        assert axis_to_ros(v, deadzone) == 0.0
    # full deflection still reads +-1, and the output is continuous at the deadzone edge
    assert axis_to_ros(32767, deadzone) == pytest.approx(-1.0, abs=1e-12)
    assert axis_to_ros(-32767, deadzone) == pytest.approx(1.0, abs=1e-12)
    assert abs(axis_to_ros(edge + 2, deadzone)) < 1e-4
    values = [axis_to_ros(v, deadzone) for v in range(-32768, 32768, 97)]
    assert all(a >= b for a, b in itertools.pairwise(values))  # monotone (decreasing: flipped)
    # rescaled linearly beyond the edge: halfway between the edge and the end reads 0.5
    mid = 32767 * (deadzone + (1 - deadzone) / 2)
    assert axis_to_ros(round(mid), deadzone) == pytest.approx(-0.5, abs=1e-4)


# -- publication timing ---------------------------------------------------------------------------


def test_init_burst_gives_one_message_after_the_coalesce_interval() -> None:
    s = JoyState(JoyConfig(coalesce_interval_ms=5, autorepeat_rate=0.0))
    for e in init_burst(n_axes=3, n_buttons=2, axis_value=-32767):
        s.handle(e, 0.0)
    assert s.poll(0.001) is None  # still coalescing
    assert s.timeout(0.001) == pytest.approx(0.004)
    sample = s.poll(0.005)
    assert sample == JoySample((1.0, 1.0, 1.0), (0, 0))
    assert s.poll(0.006) is None and s.timeout(0.006) is None  # nothing more without autorepeat


def test_buttons_publish_at_once_axes_are_coalesced() -> None:
    s = JoyState(JoyConfig(coalesce_interval_ms=10, autorepeat_rate=0.0), n_axes=2, n_buttons=2)
    s.handle(JsEvent(1, 1, B, 1), 0.0)
    assert s.poll(0.0) == JoySample((0.0, 0.0), (0, 1))
    s.handle(JsEvent(2, 32767, A, 0), 0.100)
    s.handle(JsEvent(3, -32767, A, 1), 0.105)  # inside the window: same message
    assert s.poll(0.105) is None
    assert s.poll(0.110) == JoySample((-1.0, 1.0), (0, 1))
    # a motion inside the deadzone changes nothing and publishes nothing
    s.handle(JsEvent(4, 32767, A, 0), 0.2)
    s.handle(JsEvent(5, 100, A, 0), 0.3)
    s.poll(0.25)
    s.handle(JsEvent(6, 120, A, 1), 0.4)
    assert s.poll(0.41) is not None  # axis 1 went from +1 to 0: published
    s.handle(JsEvent(7, 200, A, 1), 0.5)  # still inside the deadzone
    assert s.poll(0.6) is None


def test_zero_coalesce_publishes_every_axis_event() -> None:
    s = JoyState(JoyConfig(coalesce_interval_ms=0, autorepeat_rate=0.0))
    s.handle(JsEvent(1, 32767, A, 0), 0.0)
    assert s.poll(0.0) == JoySample((-1.0,), ())


def test_autorepeat_republishes_the_unchanged_state_at_the_rate() -> None:
    s = JoyState(JoyConfig(autorepeat_rate=20.0, coalesce_interval_ms=1))
    for e in init_burst():
        s.handle(e, 0.0)
    times = []
    t = 0.0
    while t < 1.0:
        timeout = s.timeout(t)
        assert timeout is not None
        t += timeout
        if s.poll(t) is not None:
            times.append(t)
    # first message after the INIT burst, then every 50 ms
    assert times[0] == pytest.approx(0.001)
    gaps = [b - a for a, b in itertools.pairwise(times)]
    assert gaps == pytest.approx([0.05] * len(gaps))
    assert len([t for t in times if t < 1.0]) == 20


def test_no_autorepeat_means_no_message_without_change() -> None:
    s = JoyState(JoyConfig(autorepeat_rate=0.0))
    for e in init_burst():
        s.handle(e, 0.0)
    assert s.poll(0.01) is not None
    assert s.poll(5.0) is None and s.timeout(5.0) is None


def test_message_grows_with_higher_numbered_axes_and_buttons_and_ignores_unknown_types() -> None:
    s = JoyState(JoyConfig(coalesce_interval_ms=0))
    s.handle(JsEvent(1, 1, B, 4), 0.0)
    s.handle(JsEvent(1, -32767, A, 2), 0.0)
    s.handle(JsEvent(1, 5, 0x10, 0), 0.0)
    assert s.poll(0.0) == JoySample((0.0, 0.0, 1.0), (0, 0, 0, 0, 1))
    assert s.ignored == 1


@pytest.mark.parametrize(('kwargs', 'name'), [
    ({'deadzone': 1.0}, 'deadzone'), ({'deadzone': -0.1}, 'deadzone'), ({'deadzone': float('nan')}, 'deadzone'),
    ({'autorepeat_rate': -1.0}, 'autorepeat_rate'), ({'autorepeat_rate': 5000.0}, 'autorepeat_rate'),
    ({'coalesce_interval_ms': -1}, 'coalesce_interval_ms'), ({'coalesce_interval_ms': 2.5}, 'coalesce_interval_ms'),
    ({'autorepeat_rate': 100.0, 'coalesce_interval_ms': 20}, 'coalesce_interval_ms'),
])
def test_invalid_configuration_names_the_parameter(kwargs: dict[str, object], name: str) -> None:
    with pytest.raises(ParameterError) as e:
        JoyConfig(**kwargs)
    assert e.value.name == name and 'expected' in str(e.value)


# -- the device reader on fake devices -------------------------------------------------------------


class Recorder:
    def __init__(self) -> None:
        self.samples: list[JoySample] = []
        self.status: list[ReaderStatus] = []
        self.lock = threading.Lock()

    def sample(self, s: JoySample) -> None:
        with self.lock:
            self.samples.append(s)

    def on_status(self, s: ReaderStatus) -> None:
        with self.lock:
            self.status.append(s)

    def kinds(self) -> list[str]:
        with self.lock:
            return [s.kind for s in self.status]


@pytest.fixture
def running() -> Iterator:
    """Start a JoystickReader in a thread; always stopped and joined at teardown."""
    started: list[tuple[JoystickReader, threading.Thread]] = []

    def start(path: str, rec: Recorder, **kwargs: object) -> JoystickReader:
        reader = JoystickReader(path, kwargs.pop('config', JoyConfig(autorepeat_rate=0.0)), rec.sample,
                                on_status=rec.on_status, retry_interval_s=0.05, **kwargs)
        th = threading.Thread(target=reader.run, daemon=True)
        th.start()
        started.append((reader, th))
        return reader

    yield start
    for reader, th in started:
        reader.stop()
        th.join(timeout=5.0)
        assert not th.is_alive(), 'reader thread did not stop'
        reader.close()


def open_writer(path: Path, timeout: float = 5.0) -> int:
    """Open the FIFO's write end once the reader has opened its end (ENXIO until then)."""
    def attempt() -> int | None:
        try:
            return os.open(path, os.O_WRONLY | os.O_NONBLOCK)
        except OSError as exc:
            if exc.errno == errno.ENXIO:
                return None
            raise
    return wait_for(attempt, timeout, message=f'a reader on {path}')


def test_missing_device_gives_a_clear_message_and_is_retried_until_it_appears(tmp_path: Path, running) -> None:
    path = tmp_path / 'js0'
    rec = Recorder()
    reader = running(str(path), rec)
    wait_for(lambda: len(rec.status) >= 3, 5.0, message='three open attempts')
    first, again = rec.status[0], rec.status[1]
    assert first.kind == 'unavailable' and first.first
    assert str(path) in first.message and 'plugged in' in first.message and 'retrying every 0.05 s' in first.message
    assert not again.first  # the repeats are marked so the node can throttle them
    assert reader.opened == 0 and not reader.connected
    # plug it in: a FIFO standing in for /dev/input/js0
    os.mkfifo(path)
    w = open_writer(path)
    try:
        os.write(w, events_bytes(init_burst(n_axes=2, n_buttons=3)) + JsEvent(2000, 1, B, 2).pack())
        wait_for(lambda: rec.samples and rec.samples[-1].buttons == (0, 0, 1), 5.0, message='button 2 pressed')
        assert reader.connected and rec.kinds().count('opened') == 1
        assert rec.samples[-1].axes == (0.0, 0.0)
        opened = next(s for s in rec.status if s.kind == 'opened')
        assert 'counts unknown' in opened.message  # a FIFO has no JSIOCGAXES
    finally:
        os.close(w)


def test_unplug_eof_is_reported_and_the_device_reopened(tmp_path: Path, running) -> None:
    path = tmp_path / 'js0'
    os.mkfifo(path)
    rec = Recorder()
    reader = running(str(path), rec)
    w = open_writer(path)
    os.write(w, JsEvent(1, 1, B, 0).pack())
    wait_for(lambda: rec.samples, 5.0, message='first sample')
    os.close(w)  # unplug
    wait_for(lambda: 'lost' in rec.kinds(), 5.0, message='the loss to be reported')
    lost = next(s for s in rec.status if s.kind == 'lost')
    assert 'end of file' in lost.message and str(path) in lost.message
    # re-plug: a new writer; the reader reopens by itself and the state starts afresh
    w = open_writer(path)
    try:
        os.write(w, events_bytes(init_burst(n_axes=1, n_buttons=1)) + JsEvent(5, -32767, A, 0).pack())
        wait_for(lambda: reader.opened == 2 and rec.samples[-1] == JoySample((1.0,), (0,)), 5.0,
                 message='samples from the re-plugged device')
    finally:
        os.close(w)


def test_enodev_while_reading_is_reported_and_retried(running) -> None:
    """A real USB unplug makes read() fail with ENODEV; injected here through the read function."""
    rec = Recorder()
    pipes: list[tuple[int, int]] = []

    def opener(path: str) -> int:
        r, w = os.pipe()
        os.write(w, JsEvent(1, 1, B, 0).pack())
        pipes.append((r, w))
        return r

    calls = {'n': 0}

    def read(fd: int, n: int) -> bytes:
        calls['n'] += 1
        if calls['n'] == 2:
            raise OSError(errno.ENODEV, os.strerror(errno.ENODEV))
        return os.read(fd, n)

    reader = running('/dev/input/js7', rec, opener=opener, read=read)
    try:
        wait_for(lambda: rec.samples, 5.0, message='first sample')
        os.write(pipes[0][1], JsEvent(2, 0, B, 0).pack())  # makes the device readable: read #2 fails
        wait_for(lambda: reader.opened >= 2 and len(rec.samples) >= 2, 5.0, message='reopen after ENODEV')
        lost = next(s for s in rec.status if s.kind == 'lost')
        assert 'ENODEV' in lost.message and '/dev/input/js7' in lost.message
    finally:
        reader.stop()
        for _, w in pipes:
            os.close(w)


def test_a_failing_callback_does_not_kill_the_reader(running) -> None:
    rec = Recorder()
    r, w = os.pipe()

    def boom(sample: JoySample) -> None:
        rec.sample(sample)
        raise RuntimeError('publisher gone')

    reader = JoystickReader('/dev/input/js0', JoyConfig(autorepeat_rate=0.0, coalesce_interval_ms=0), boom,
                            on_status=rec.on_status, opener=lambda p: r, retry_interval_s=0.05)
    th = threading.Thread(target=reader.run, daemon=True)
    th.start()
    try:
        # press and release in one write: both states must be published
        os.write(w, JsEvent(1, 1, B, 0).pack() + JsEvent(2, 0, B, 0).pack())
        wait_for(lambda: len(rec.samples) >= 2, 5.0, message='two samples despite the failing callback')
        assert 'callback_error' in rec.kinds() and th.is_alive()
        assert [x.buttons for x in rec.samples[:2]] == [(1,), (0,)]
    finally:
        reader.stop()
        th.join(timeout=5.0)
        reader.close()
        os.close(w)


def test_permission_denied_hint_names_the_input_group() -> None:
    e = DeviceUnavailable('/dev/input/js0', PermissionError(errno.EACCES, 'Permission denied'))
    assert 'input' in e.hint and '/dev/input/js0' in str(e)


def test_stop_returns_promptly_while_waiting_for_a_missing_device(tmp_path: Path) -> None:
    rec = Recorder()
    reader = JoystickReader(str(tmp_path / 'none'), JoyConfig(), rec.sample, on_status=rec.on_status,
                            retry_interval_s=30.0)
    th = threading.Thread(target=reader.run, daemon=True)
    th.start()
    wait_for(lambda: rec.status, 5.0)
    reader.stop()
    th.join(timeout=2.0)  # far less than the 30 s retry interval
    assert not th.is_alive()
    reader.close()
