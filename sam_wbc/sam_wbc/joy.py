"""Linux joystick (``/dev/input/jsN``) decoding with the ROS ``joy`` package's conventions (no rclpy).

The kernel's joystick API (``Documentation/input/joydev/joystick-api.rst``) delivers 8-byte
``struct js_event`` records: ``u32 time`` [ms], ``s16 value``, ``u8 type``, ``u8 number``, in
host byte order. ``type`` is ``JS_EVENT_BUTTON`` (0x01) or ``JS_EVENT_AXIS`` (0x02), or-ed with
``JS_EVENT_INIT`` (0x80) for the synthetic events that report the initial state right after
``open()``.

Conventions copied from ``joy``/``joy_linux`` so that ``sam-joy`` is a drop-in replacement:

- axes in [-1, 1], **sign flipped** (stick up / left gives +1, the kernel reports -32767);
  -32768 is treated as -32767 so the range is symmetric;
- a deadzone with rescaling: ``|raw| <= deadzone * 32767`` gives 0, beyond it the value is
  rescaled so full deflection still reads ±1 (no jump at the deadzone edge);
- buttons 0/1; the message grows as higher-numbered axes/buttons appear (devices that cannot
  report their counts, e.g. a pipe in a test);
- button changes publish immediately; axis changes and the INIT burst are coalesced for
  ``coalesce_interval`` so one stick motion across two axes gives one message;
- with ``autorepeat_rate > 0`` the last state is re-published at that rate while nothing
  changes (so a subscriber can detect a dead joystick by a timeout).

:class:`JoyState` is the pure state machine (events in, samples out, time injected);
:class:`JoystickReader` adds the file handling: open, read, and on a missing or unplugged
device (``ENOENT``, ``ENODEV``, EOF) report a clear status and retry.
"""

from __future__ import annotations

import errno
import fcntl
import math
import os
import select
import struct
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import NamedTuple

from .errors import ParameterError, TeleopError

JS_EVENT_BUTTON = 0x01
JS_EVENT_AXIS = 0x02
JS_EVENT_INIT = 0x80
#: ``struct js_event`` in host byte order with standard sizes: u32, s16, u8, u8.
JS_EVENT_FORMAT = '=IhBB'
JS_EVENT_SIZE = struct.calcsize(JS_EVENT_FORMAT)
#: ``ioctl`` requests of ``linux/joystick.h``: ``_IOR('j', 0x11, __u8)`` and ``_IOR('j', 0x12, __u8)``.
JSIOCGAXES = 0x80016A11
JSIOCGBUTTONS = 0x80016A12
#: Largest axis magnitude the kernel reports (joydev clamps to ±32767; -32768 can occur).
AXIS_MAX = 32767.0


class JsEvent(NamedTuple):
    """One ``struct js_event``: ``time`` [ms, wraps], ``value``, ``type`` bits, ``number``."""

    time: int
    value: int
    type: int
    number: int

    @property
    def is_init(self) -> bool:
        return bool(self.type & JS_EVENT_INIT)

    def pack(self) -> bytes:
        """The 8 bytes the kernel would deliver for this event (used by fake devices in tests)."""
        return struct.pack(JS_EVENT_FORMAT, self.time & 0xFFFFFFFF, self.value, self.type, self.number)


def decode_events(buffer: bytes) -> tuple[list[JsEvent], bytes]:
    """Split ``buffer`` into whole ``js_event`` records; returns them and the trailing partial bytes.

    A read from a real device always returns whole records, but a pipe (or a partial read)
    may not, so the caller keeps the remainder and prepends it to the next read.
    """
    n = len(buffer) - len(buffer) % JS_EVENT_SIZE
    events = [JsEvent(*fields) for fields in struct.iter_unpack(JS_EVENT_FORMAT, buffer[:n])]
    return events, buffer[n:]


def axis_to_ros(value: int, deadzone: float) -> float:
    """Kernel axis value -> ROS ``Joy`` axis in [-1, 1] (sign flipped, deadzone rescaled).

    Same arithmetic as ``joy``'s ``convertRawAxisValueToROS``: subtract the deadzone from the
    magnitude, then scale by ``-1 / ((1 - deadzone) * 32767)``.
    """
    v = max(float(value), -AXIS_MAX)
    dz = AXIS_MAX * deadzone
    if v > dz:
        v -= dz
    elif v < -dz:
        v += dz
    else:
        return 0.0
    return min(1.0, max(-1.0, -v / ((1.0 - deadzone) * AXIS_MAX)))


@dataclass(frozen=True)
class JoyConfig:
    """Settings named after ``joy_node``'s parameters.

    ``deadzone`` [-] in [0, 1); ``autorepeat_rate`` [Hz] (0 = publish on change only);
    ``coalesce_interval_ms`` [ms] (0 = publish every axis event at once).
    """

    deadzone: float = 0.05
    autorepeat_rate: float = 20.0
    coalesce_interval_ms: int = 1

    #: Beyond this the node would flood the graph (and ``joy`` itself caps at 1 kHz).
    MAX_AUTOREPEAT_RATE = 1000.0

    def __post_init__(self) -> None:
        d = self.deadzone
        if not (isinstance(d, (int, float)) and math.isfinite(d) and 0.0 <= d < 1.0):
            raise ParameterError('deadzone', d, '[0, 1) (fraction of full deflection)')
        r = self.autorepeat_rate
        if not (isinstance(r, (int, float)) and math.isfinite(r) and 0.0 <= r <= self.MAX_AUTOREPEAT_RATE):
            raise ParameterError('autorepeat_rate', r, f'[0, {self.MAX_AUTOREPEAT_RATE:g}] Hz (0 disables)')
        c = self.coalesce_interval_ms
        if isinstance(c, bool) or not isinstance(c, int) or not 0 <= c <= 1000:
            raise ParameterError('coalesce_interval_ms', c, 'an integer in [0, 1000] ms')
        if self.autorepeat_rate > 0.0 and self.coalesce_interval_ms / 1000.0 > 1.0 / self.autorepeat_rate:
            raise ParameterError('coalesce_interval_ms', c,
                                 f'<= the autorepeat period {1000.0 / self.autorepeat_rate:g} ms '
                                 f'(autorepeat_rate = {self.autorepeat_rate:g} Hz)')

    @property
    def coalesce_interval_s(self) -> float:
        return self.coalesce_interval_ms / 1000.0


@dataclass(frozen=True)
class JoySample:
    """One ``sensor_msgs/Joy`` worth of state: ``axes`` in [-1, 1], ``buttons`` 0/1."""

    axes: tuple[float, ...]
    buttons: tuple[int, ...]


class JoyState:
    """Joystick state and publication timing, driven by events and an injected clock.

    ``handle(event, now)`` for each event, then ``poll(now)`` returns a sample when one is due;
    ``timeout(now)`` says how long the caller may wait for the next event [s] (None = forever).
    """

    def __init__(self, config: JoyConfig, *, n_axes: int = 0, n_buttons: int = 0) -> None:
        self.config = config
        self.axes = [0.0] * n_axes
        self.buttons = [0] * n_buttons
        self._publish_now = False
        self._pending_since: float | None = None  # coalesce window start
        self._last_publish: float | None = None
        self.events = 0
        self.ignored = 0  # events of an unknown type

    def handle(self, event: JsEvent, now: float) -> None:
        """Apply one event (INIT or not) at time ``now`` [s]."""
        self.events += 1
        kind = event.type & ~JS_EVENT_INIT
        if kind == JS_EVENT_BUTTON:
            _grow(self.buttons, event.number, 0)
            self.buttons[event.number] = 1 if event.value else 0
            if event.is_init:
                self._start_window(now)
            else:
                self._publish_now = True
        elif kind == JS_EVENT_AXIS:
            _grow(self.axes, event.number, 0.0)
            new = axis_to_ros(event.value, self.config.deadzone)
            # Motion inside the deadzone changes nothing: do not publish for it (as joy does).
            if new != self.axes[event.number] or event.is_init:
                self.axes[event.number] = new
                self._start_window(now)
        else:
            self.ignored += 1

    def _start_window(self, now: float) -> None:
        if self.config.coalesce_interval_ms == 0:
            self._publish_now = True
        elif self._pending_since is None:
            self._pending_since = now

    #: Deadlines count as reached this early [s]: ``now + (deadline - now)`` need not round to
    #: ``deadline``, and a caller that sleeps exactly :meth:`timeout` must find the sample due.
    DEADLINE_TOLERANCE_S = 1e-9

    def _deadline(self) -> float | None:
        deadlines = []
        if self._pending_since is not None:
            deadlines.append(self._pending_since + self.config.coalesce_interval_s)
        if self.config.autorepeat_rate > 0.0 and self._last_publish is not None:
            deadlines.append(self._last_publish + 1.0 / self.config.autorepeat_rate)
        return min(deadlines) if deadlines else None

    def poll(self, now: float) -> JoySample | None:
        """The sample to publish at ``now`` [s], if any (change, coalesce expiry or autorepeat)."""
        deadline = self._deadline()
        if not (self._publish_now or (deadline is not None and now >= deadline - self.DEADLINE_TOLERANCE_S)):
            return None
        self._publish_now = False
        self._pending_since = None
        self._last_publish = now
        return JoySample(tuple(self.axes), tuple(self.buttons))

    def timeout(self, now: float) -> float | None:
        """Seconds until :meth:`poll` may next return a sample without a new event (None: never)."""
        if self._publish_now:
            return 0.0
        deadline = self._deadline()
        return None if deadline is None else max(0.0, deadline - now)


def _grow(values: list, index: int, fill: float) -> None:
    if index >= len(values):
        values.extend([fill] * (index + 1 - len(values)))


# --------------------------------------------------------------------------------------------
# Device handling


class JoystickError(TeleopError):
    """Root of the joystick device errors."""


class DeviceUnavailable(JoystickError):
    """The device cannot be opened (missing, no permission); ``hint`` tells the operator what to do."""

    def __init__(self, path: str, err: OSError) -> None:
        self.path, self.errno = path, err.errno
        if err.errno in (errno.ENOENT, errno.ENODEV, errno.ENXIO):
            hint = 'no such device: is the joystick plugged in? (`ls /dev/input/js*`)'
        elif err.errno in (errno.EACCES, errno.EPERM):
            hint = 'permission denied: add the user to the `input` group (then log in again)'
        else:
            hint = os.strerror(err.errno or 0)
        self.hint = hint
        super().__init__(f'cannot open joystick {path}: {hint}')


class DeviceLost(JoystickError):
    """An open device stopped delivering (EOF, ``ENODEV``: unplugged, or another read error)."""

    def __init__(self, path: str, why: str) -> None:
        self.path, self.why = path, why
        super().__init__(f'joystick {path} lost ({why})')


def open_device(path: str) -> int:
    """``open(path, O_RDONLY | O_NONBLOCK)``; raises :class:`DeviceUnavailable` with a hint."""
    try:
        return os.open(path, os.O_RDONLY | os.O_NONBLOCK)
    except OSError as exc:
        raise DeviceUnavailable(path, exc) from exc


def query_counts(fd: int) -> tuple[int, int] | None:
    """``(axes, buttons)`` from the ``JSIOCGAXES``/``JSIOCGBUTTONS`` ioctls; None if unsupported (a pipe)."""
    try:
        axes = fcntl.ioctl(fd, JSIOCGAXES, b'\0')[0]
        buttons = fcntl.ioctl(fd, JSIOCGBUTTONS, b'\0')[0]
    except OSError:
        return None
    return int(axes), int(buttons)


@dataclass(frozen=True)
class ReaderStatus:
    """A status change of :class:`JoystickReader` for the log: ``kind`` is 'opened',
    'unavailable', 'lost' or 'callback_error'; ``message`` is operator-ready; ``first`` is False for the repeats
    of the same failure (so the node can throttle them)."""

    kind: str
    message: str
    first: bool = True


class JoystickReader:
    """Reads ``js_event`` records from ``path`` and calls ``on_sample`` with due :class:`JoySample`.

    Runs in the caller's thread (:meth:`run`) until :meth:`stop`. A device that is missing or
    lost is retried every ``retry_interval_s`` [s]; ``on_status`` hears every transition. The
    opener and the read function are injectable (the ``canopen`` habit of injectable buses),
    and ``clock`` gives the time base of :class:`JoyState`.
    """

    READ_CHUNK = 64 * JS_EVENT_SIZE
    #: Longest wait in ``select`` when nothing is scheduled [s]: bounds the shutdown latency
    #: only if the wake-up pipe were to fail; normally :meth:`stop` wakes the loop at once.
    IDLE_WAIT_S = 1.0

    def __init__(self, path: str, config: JoyConfig, on_sample: Callable[[JoySample], None], *,
                 on_status: Callable[[ReaderStatus], None] | None = None, retry_interval_s: float = 1.0,
                 opener: Callable[[str], int] = open_device, read: Callable[[int, int], bytes] = os.read,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if not (isinstance(retry_interval_s, (int, float)) and math.isfinite(retry_interval_s)
                and 0.0 < retry_interval_s <= 60.0):
            raise ParameterError('retry_interval_s', retry_interval_s, '(0, 60] s')
        self.path, self.config = path, config
        self.on_sample, self.on_status = on_sample, on_status or (lambda s: None)
        self.retry_interval_s = retry_interval_s
        self._opener, self._read, self._clock = opener, read, clock
        self._stop = threading.Event()
        self._wake_r, self._wake_w = os.pipe()
        self.state: JoyState | None = None
        self.opened = 0  # successful opens, for tests and diagnostics
        self.samples = 0

    @property
    def connected(self) -> bool:
        return self.state is not None

    def stop(self) -> None:
        """Make :meth:`run` return soon (thread-safe)."""
        self._stop.set()
        try:
            os.write(self._wake_w, b'x')
        except OSError:
            pass

    def close(self) -> None:
        for fd in (self._wake_r, self._wake_w):
            try:
                os.close(fd)
            except OSError:
                pass

    def run(self) -> None:
        """Open / read / retry until :meth:`stop`."""
        last_failure: str | None = None
        while not self._stop.is_set():
            try:
                fd = self._opener(self.path)
            except DeviceUnavailable as exc:
                self.on_status(ReaderStatus('unavailable', f'{exc}; retrying every {self.retry_interval_s:g} s',
                                            first=last_failure != str(exc)))
                last_failure = str(exc)
                self._sleep(self.retry_interval_s)
                continue
            last_failure = None
            self.opened += 1
            try:
                self._serve(fd)
            except DeviceLost as exc:
                self.on_status(ReaderStatus('lost', f'{exc}; retrying every {self.retry_interval_s:g} s'))
                # A FIFO or a flaky USB hub may reopen at once and fail again at once: pace it.
                self._sleep(self.retry_interval_s)
            finally:
                self.state = None
                try:
                    os.close(fd)
                except OSError:
                    pass

    def _sleep(self, seconds: float) -> None:
        r, _, _ = select.select([self._wake_r], [], [], seconds)
        if r:
            os.read(self._wake_r, 64)

    def _serve(self, fd: int) -> None:
        counts = query_counts(fd)
        n_axes, n_buttons = counts if counts is not None else (0, 0)
        self.state = state = JoyState(self.config, n_axes=n_axes, n_buttons=n_buttons)
        what = f'{n_axes} axes, {n_buttons} buttons' if counts else 'axis/button counts unknown (not a joydev device)'
        self.on_status(ReaderStatus('opened', f'opened joystick {self.path} ({what}); '
                                              f'deadzone {self.config.deadzone:g}, '
                                              f'autorepeat {self.config.autorepeat_rate:g} Hz'))
        pending = b''
        while not self._stop.is_set():
            timeout = state.timeout(self._clock())
            r, _, _ = select.select([fd, self._wake_r], [], [], self.IDLE_WAIT_S if timeout is None else timeout)
            if self._wake_r in r:
                os.read(self._wake_r, 64)
                continue
            if fd in r:
                try:
                    data = self._read(fd, self.READ_CHUNK)
                except BlockingIOError:
                    data = None
                except OSError as exc:
                    name = errno.errorcode.get(exc.errno or 0, str(exc.errno))
                    raise DeviceLost(self.path, f'{name}: {os.strerror(exc.errno or 0)}') from exc
                if data == b'':
                    raise DeviceLost(self.path, 'end of file: device closed or unplugged')
                if data:
                    events, pending = decode_events(pending + data)
                    now = self._clock()
                    for e in events:
                        state.handle(e, now)
                        # Poll after every event: a press and its release read in one chunk
                        # must give two messages, or the press would be lost.
                        self._emit(state.poll(now))
            self._emit(state.poll(self._clock()))

    def _emit(self, sample: JoySample | None) -> None:
        if sample is None:
            return
        self.samples += 1
        try:
            self.on_sample(sample)
        except Exception as exc:  # noqa: BLE001 - a publisher hiccup must not end the reader
            self.on_status(ReaderStatus('callback_error', f'publishing a joystick sample failed: {exc!r}'))


def events_bytes(events: Iterable[JsEvent]) -> bytes:
    """Concatenated records of ``events`` (to feed a fake device)."""
    return b''.join(e.pack() for e in events)
