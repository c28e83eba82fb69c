"""The cable-length commands of the driver: plausibility (clamped or rejected), and the hand-over
to the cycle (at once on the wall clock; by the period of their stamps on simulated time)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .errors import CommandError
from .status import CommandResult, _Command


class Commands:
    """:meth:`command` and :meth:`hold_commands` of :class:`~.driver.WinchDriver` (a base class of it;
    any thread)."""

    def command(self, lengths: Sequence[float] | np.ndarray, velocity: Sequence[float] | np.ndarray | None = None,
                stamp: float | None = None) -> CommandResult:
        """Set the desired cable lengths [m] (+ optional feed-forward rates [m/s]).

        ``stamp`` [s]: the time the command is for, on the driver's clock (None = now). On
        simulated time the node passes the message's stamp (the step whose force produced it),
        so that the cycle uses the same command at the same period in every run.

        Plausibility (the profile never exceeds ``max_rate`` and ``max_accel`` whatever the
        command, so these guard against a broken or foreign producer):

        - clamped and reported: lengths outside the cable range (into it); feed-forward rates
          beyond ``max_rate`` (to it: the profile cannot go faster);
        - rejected with :class:`CommandError`, the previous command staying in force: NaN/Inf,
          a wrong count, a feed-forward rate beyond twice ``max_rate`` (no producer within the
          cable speed limit sends it), and a jump: lengths (after the clamp) farther from the
          last accepted command, while that one is fresh (``command_timeout_s``), than
          ``max_rate`` x the time between them + ``max_command_jump_m``.

        The acceleration a command implies is not checked: the profile limits it to ``max_accel``.
        """
        n = self._n
        l = np.asarray(lengths, dtype=float).reshape(-1)
        if l.shape != (n,):
            raise CommandError(f'expected {n} cable lengths, got {l.shape[0]}')
        if not np.isfinite(l).all():
            raise CommandError(f'non-finite cable lengths {l.tolist()} rejected; holding the last good command')
        v = np.zeros(n) if velocity is None or len(velocity) == 0 else np.asarray(velocity, dtype=float).reshape(-1)
        if v.shape != (n,):
            raise CommandError(f'expected {n} cable rates (or none), got {v.shape[0]}')
        if not np.isfinite(v).all():
            raise CommandError(f'non-finite cable rates {v.tolist()} rejected; holding the last good command')
        c = self.config
        names = c.names
        fast = np.abs(v) > 2.0 * c.max_rate
        if fast.any():
            parts = [f'{names[i]}: {v[i]:+.3f} m/s' for i in np.flatnonzero(fast)]
            raise CommandError(f'implausible cable rates ({"; ".join(parts)}: beyond twice max_rate '
                               f'{c.max_rate:g} m/s) rejected; holding the last good command')
        clamped, was = self.rigging.clamp(l)
        arrival = self._clock() if stamp is None else float(stamp)
        last = self._last_accepted
        if c.max_command_jump_m > 0 and last is not None and 0.0 <= arrival - last[1] <= c.command_timeout_s:
            reach = c.max_rate * (arrival - last[1]) + c.max_command_jump_m
            jump = np.abs(clamped - last[0])
            if (jump > reach).any():
                parts = [f'{names[i]}: {last[0][i]:.4f} m -> {clamped[i]:.4f} m' for i in np.flatnonzero(jump > reach)]
                raise CommandError(f'implausible jump of the cable lengths ({"; ".join(parts)}; more than '
                                   f'{reach:.3f} m = max_rate x {arrival - last[1]:.3f} s + max_command_jump_m '
                                   f'{c.max_command_jump_m:g} m) rejected; holding the last good command')
        notes = []
        if was.any():
            parts = [f'{names[i]}: {l[i]:.4f} m -> {clamped[i]:.4f} m' for i in np.flatnonzero(was)]
            notes.append(f'command outside the cable range [{self.rigging.length_min}, {self.rigging.length_max}] m '
                         f'clamped ({"; ".join(parts)})')
            v = np.where(was, 0.0, v)  # no feed-forward beyond the range
        over = np.abs(v) > c.max_rate
        if over.any():
            # the cables only, not the rates: the status message (and its log line) stays the same
            # while a stream goes on being clamped
            notes.append(f'cable rates beyond max_rate {c.max_rate:g} m/s clamped '
                         f'({", ".join(names[i] for i in np.flatnonzero(over))})')
            v = np.clip(v, -c.max_rate, c.max_rate)
        message = '; '.join(notes)
        self._last_accepted = (clamped, arrival)
        inc = self.rigging.lengths_to_increments(clamped)
        rates = self.rigging.rates_to_increments(v)
        cmd = _Command(tuple(int(x) for x in inc), tuple(float(x) for x in rates), arrival)
        sc = self._sim_clock
        with self._lock:
            if sc is None:  # on simulated time the cycle picks the command of its period
                self._command = cmd
            self._clamped = was | over
            self._command_note = message
            self._hold_reason = ''
        if sc is not None:
            with sc.cv:
                self._sim_cmds.append(cmd)
                self._cmd_stream = True
                sc.cv.notify_all()
        return CommandResult(clamped, was, message)

    def hold_commands(self, reason: str) -> None:
        """Stop following the commands now, as on a command timeout: the profile brakes to a stop
        and holds until the next :meth:`command` (any thread).

        For commands the caller refuses (e.g. two writers on the command topic): ``reason`` is
        shown in the status message meanwhile. On simulated time the cycle no longer waits for
        the command of each period.
        """
        sc = self._sim_clock
        with self._lock:
            self._command = None
            self._hold_reason = reason
            self._last_accepted = None
        if sc is not None:
            with sc.cv:
                self._sim_cmds.clear()
                self._cmd_stream = False
                sc.cv.notify_all()
