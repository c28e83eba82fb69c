"""Preprogrammed EE trajectories as pure functions of time (no rclpy).

Two shapes, both closed paths relative to an *anchor* (the measured EE pose at start, frame
``hook``), the orientation held at the anchor's:

- ``lateral`` — the paper's experiment 1: the EE moves sideways by ``amplitude_m`` along
  ``direction`` and back, which shifts the arm's weight sideways so the COM task has to move
  the platform (with ``symmetric`` it goes to +A, then -A, then back to 0);
- ``pick_and_place`` — approach (above the pick point, ``amplitude_m / 2`` back along
  ``direction``), descend ``lift_m``, grasp pause, lift, transfer ``amplitude_m`` along
  ``direction``, descend (place), release pause, lift, return to the anchor.

A path is a list of straight segments between waypoints; each segment is timed with a
``minimum_jerk`` (10τ³ − 15τ⁴ + 6τ⁵: zero velocity *and* acceleration at both ends) or
``sinusoidal`` ((1 − cos πτ) / 2: zero velocity at both ends) profile, so the path is C¹
(C² for minimum jerk) everywhere, including between repetitions. Segment durations are
proportional to their lengths, so every segment has the same peak speed, which is
``peak_speed_mps`` and is checked against ``max_speed_mps`` at construction.

Everything is deterministic in ``t`` [s since the start of the trajectory]: bags replay exactly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .errors import ParameterError
from .pose import Pose

SHAPES = ('lateral', 'pick_and_place')
TIMINGS = ('minimum_jerk', 'sinusoidal')
#: Peak of ds/dτ of each timing law (the speed factor of a unit segment of unit duration).
PEAK_RATE = {'minimum_jerk': 1.875, 'sinusoidal': math.pi / 2.0}


def blend(tau: np.ndarray, timing: str) -> tuple[np.ndarray, np.ndarray]:
    """Timing law ``s(τ)`` and ``ds/dτ`` for ``τ`` in [0, 1] (clipped), ``s(0) = 0``, ``s(1) = 1``."""
    t = np.clip(np.asarray(tau, dtype=float), 0.0, 1.0)
    if timing == 'minimum_jerk':
        t2 = t * t
        return t2 * t * (10.0 - 15.0 * t + 6.0 * t2), 30.0 * t2 * (1.0 - 2.0 * t + t2)
    if timing == 'sinusoidal':
        # sin(pi) is 1.2e-16, not 0: make the rest at the waypoints exact.
        rate = np.where((t > 0.0) & (t < 1.0), 0.5 * math.pi * np.sin(math.pi * t), 0.0)
        return 0.5 * (1.0 - np.cos(math.pi * t)), rate
    raise ParameterError('timing', timing, f'one of {list(TIMINGS)}')


@dataclass(frozen=True)
class TrajectoryConfig:
    """Shape and timing of a trajectory (names are the node's parameters).

    ``amplitude_m`` [m]: lateral displacement, or the pick-to-place distance; ``duration_s`` [s]:
    one repetition (including the grasp/release pauses); ``start_delay_s`` [s]: hold at the
    anchor before the first repetition; ``direction``: displacement direction in ``hook``
    (normalised; horizontal for ``pick_and_place``); ``lift_m`` [m]: descend/lift height of
    pick-and-place; ``grasp_pause_s`` [s]: each pause of pick-and-place; ``max_speed_mps``
    [m/s]: the peak EE speed the timing may reach.
    """

    shape: str = 'lateral'
    timing: str = 'minimum_jerk'
    amplitude_m: float = 0.15
    #: 30 s: 15 cm out in 15 s and back (peak EE speed 0.019 m/s), the slow, smooth arm motion of
    #: the paper's experiment 1. sam-wbc tracks the path's velocity (from the targets' stamps), so
    #: the COM does not lag the moving EE (within 0.01 mm in the in-process closed loop).
    duration_s: float = 30.0
    repetitions: int = 1
    start_delay_s: float = 1.0
    direction: tuple[float, float, float] = (0.0, 1.0, 0.0)
    symmetric: bool = False
    lift_m: float = 0.10
    grasp_pause_s: float = 1.0
    max_speed_mps: float = 0.25

    #: The arm reaches ~1 m from its shoulder: larger amplitudes are a unit mistake.
    MAX_AMPLITUDE = 0.6

    def __post_init__(self) -> None:
        if self.shape not in SHAPES:
            raise ParameterError('shape', self.shape, f'one of {list(SHAPES)}')
        if self.timing not in TIMINGS:
            raise ParameterError('timing', self.timing, f'one of {list(TIMINGS)}')
        _finite_in('amplitude_m', self.amplitude_m, 0.0, self.MAX_AMPLITUDE, 'm', lo_open=True)
        _finite_in('duration_s', self.duration_s, 0.0, 3600.0, 's', lo_open=True)
        if isinstance(self.repetitions, bool) or not isinstance(self.repetitions, int) or not 1 <= self.repetitions <= 10000:
            raise ParameterError('repetitions', self.repetitions, 'an integer in [1, 10000]')
        _finite_in('start_delay_s', self.start_delay_s, 0.0, 3600.0, 's')
        _finite_in('lift_m', self.lift_m, 0.0, self.MAX_AMPLITUDE, 'm')
        _finite_in('grasp_pause_s', self.grasp_pause_s, 0.0, 60.0, 's')
        _finite_in('max_speed_mps', self.max_speed_mps, 0.0, 2.0, 'm/s', lo_open=True)
        d = np.asarray(self.direction, dtype=float)
        if d.shape != (3,) or not np.all(np.isfinite(d)) or np.linalg.norm(d) < 1e-9:
            raise ParameterError('direction', list(self.direction), 'three finite numbers, not all zero (hook)')
        if self.shape == 'pick_and_place':
            if np.linalg.norm(d[:2]) < 1e-9:
                raise ParameterError('direction', list(self.direction),
                                     'a direction with a horizontal part for pick_and_place (it transfers sideways)')
            if self.duration_s <= 2.0 * self.grasp_pause_s:
                raise ParameterError('duration_s', self.duration_s,
                                     f'> 2 * grasp_pause_s = {2.0 * self.grasp_pause_s:g} s (time left to move)')

    @property
    def unit_direction(self) -> np.ndarray:
        d = np.asarray(self.direction, dtype=float)
        if self.shape == 'pick_and_place':
            d = np.array([d[0], d[1], 0.0])
        return d / np.linalg.norm(d)


def _finite_in(name: str, v: object, lo: float, hi: float, unit: str, *, lo_open: bool = False) -> None:
    ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
    ok = ok and (v > lo if lo_open else v >= lo) and v <= hi
    if not ok:
        raise ParameterError(name, v, f'{"(" if lo_open else "["}{lo:g}, {hi:g}] {unit}')


@dataclass(frozen=True)
class Segment:
    """A straight move from ``start`` to ``end`` (displacements from the anchor [m]) in ``duration`` [s]."""

    label: str
    start: np.ndarray
    end: np.ndarray
    duration: float

    @property
    def length(self) -> float:
        return float(np.linalg.norm(self.end - self.start))


@dataclass(frozen=True)
class TrajectorySample:
    """The trajectory at one time: target ``pose``, ``velocity`` [m/s] (hook), where we are.

    ``repetition`` counts from 1 (0 during the start delay); ``segment`` is the current
    segment's label ('start_delay', 'done' outside the path); ``progress`` in [0, 1] of the
    whole run; ``done`` once the last repetition finished.
    """

    pose: Pose
    velocity: np.ndarray
    repetition: int
    segment: str
    progress: float
    done: bool


@dataclass(frozen=True)
class Trajectory:
    """A configured path around an anchor pose; :meth:`sample` is a pure function of time."""

    config: TrajectoryConfig
    anchor: Pose
    segments: tuple[Segment, ...] = field(init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, 'segments', tuple(build_segments(self.config)))
        peak = self.peak_speed_mps
        if peak > self.config.max_speed_mps + 1e-12:
            need = self.config.duration_s * peak / self.config.max_speed_mps
            raise ParameterError('duration_s', self.config.duration_s,
                                 f'>= {need:.3g} s for this path (its peak speed {peak:.3g} m/s exceeds '
                                 f'max_speed_mps = {self.config.max_speed_mps:g} m/s)')

    @property
    def cycle_s(self) -> float:
        """Duration of one repetition [s]."""
        return float(sum(s.duration for s in self.segments))

    @property
    def total_s(self) -> float:
        """Start delay plus every repetition [s]."""
        return self.config.start_delay_s + self.config.repetitions * self.cycle_s

    @property
    def peak_speed_mps(self) -> float:
        """Largest EE speed along the path [m/s] (analytic: timing peak × length / duration)."""
        k = PEAK_RATE[self.config.timing]
        return max((k * s.length / s.duration for s in self.segments if s.length > 0.0), default=0.0)

    def displacement(self, t: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """Displacement from the anchor [m] and velocity [m/s] at times ``t`` [s]; shapes (..., 3)."""
        t = np.asarray(t, dtype=float)
        tc = np.clip(t - self.config.start_delay_s, 0.0, self.config.repetitions * self.cycle_s)
        # Time within the cycle; the end of the last repetition maps to the end of the cycle.
        local = np.where(tc >= self.config.repetitions * self.cycle_s, self.cycle_s, np.mod(tc, self.cycle_s))
        d = np.zeros((*t.shape, 3))
        v = np.zeros((*t.shape, 3))
        t0 = 0.0
        for seg in self.segments:
            inside = (local >= t0) & (local <= t0 + seg.duration)
            if np.any(inside):
                s, ds = blend((local - t0) / seg.duration, self.config.timing)
                delta = seg.end - seg.start
                d = np.where(inside[..., None], seg.start + s[..., None] * delta, d)
                v = np.where(inside[..., None], (ds / seg.duration)[..., None] * delta, v)
            t0 += seg.duration
        return d, v

    def positions(self, t: np.ndarray | float) -> np.ndarray:
        """Target positions [m] in ``hook`` at times ``t`` [s], shape (..., 3)."""
        return self.anchor.position + self.displacement(t)[0]

    def sample(self, t: float) -> TrajectorySample:
        """Target pose and bookkeeping at time ``t`` [s] since the trajectory started."""
        cfg = self.config
        d, v = self.displacement(t)
        pose = Pose(self.anchor.position + d, self.anchor.orientation)
        run = t - cfg.start_delay_s
        done = t >= self.total_s
        if run < 0.0:
            rep, label = 0, 'start_delay'
        elif done:
            rep, label = cfg.repetitions, 'done'
        else:
            rep = min(int(run // self.cycle_s), cfg.repetitions - 1)
            local, t0, label = run - rep * self.cycle_s, 0.0, self.segments[-1].label
            for seg in self.segments:
                if local < t0 + seg.duration:
                    label = seg.label
                    break
                t0 += seg.duration
            rep += 1
        progress = min(1.0, max(0.0, t / self.total_s)) if self.total_s > 0 else 1.0
        return TrajectorySample(pose, v, rep, label, progress, done)


def build_segments(cfg: TrajectoryConfig) -> list[Segment]:
    """The segments of one repetition of ``cfg``'s shape (displacements from the anchor)."""
    u, a, T = cfg.unit_direction, cfg.amplitude_m, cfg.duration_s
    zero = np.zeros(3)
    if cfg.shape == 'lateral':
        if cfg.symmetric:
            return [Segment('out', zero, a * u, T / 4), Segment('across', a * u, -a * u, T / 2),
                    Segment('back', -a * u, zero, T / 4)]
        return [Segment('out', zero, a * u, T / 2), Segment('back', a * u, zero, T / 2)]
    h = np.array([0.0, 0.0, cfg.lift_m])
    above_pick, above_place = -0.5 * a * u, 0.5 * a * u
    moves = [('approach', zero, above_pick), ('descend', above_pick, above_pick - h),
             ('grasp', above_pick - h, above_pick - h), ('lift', above_pick - h, above_pick),
             ('transfer', above_pick, above_place), ('place', above_place, above_place - h),
             ('release', above_place - h, above_place - h), ('lift', above_place - h, above_place),
             ('return', above_place, zero)]
    lengths = [float(np.linalg.norm(e - s)) for _, s, e in moves]
    t_move = T - 2.0 * cfg.grasp_pause_s
    total = sum(lengths)
    segs = []
    for (label, s, e), length in zip(moves, lengths):
        if label in ('grasp', 'release'):
            segs.append(Segment(label, s, e, cfg.grasp_pause_s))
        elif length > 0.0:  # lift_m = 0 makes descend/lift empty: drop them
            segs.append(Segment(label, s, e, t_move * length / total))
    return [s for s in segs if s.duration > 0.0]
