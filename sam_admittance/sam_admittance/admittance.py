"""Admittance interface of the platform: tau_p -> x_p^des -> cable lengths (docs/design.md §8).

Per axis (diagonal M_adm = m, D_adm = d) the admittance ``m xdd + d xd = tau`` is integrated
*exactly* for a force held constant over the step (zero-order hold), with ``a = d/m``,
``e = exp(-a dt)``, ``v_inf = tau/d``:

    xd(t+dt) = v_inf + (xd - v_inf) e
    x(t+dt)  = x + v_inf dt + (xd - v_inf) (1 - e) / a

so a constant force gives exactly the steady velocity ``D^-1 tau`` at any step size.

Limits, applied in this order to the integrated state; whenever one acts, the *reachable*
state is what is published and kept (the admittance never winds up beyond the limits):

1. speed: ``|xd| <= max_speed`` (norm; every cable rate ``|u_i . xd|`` is then below it too);
2. platform box ``workspace_min .. workspace_max`` (the reduced model's prismatic limits):
   position clipped, outward velocity components zeroed;
3. cable range ``[length_min, length_max]``: each violating cable is corrected by a Newton step
   along its IK Jacobian row ``u_i`` (``x <- x - (l_i - l_clamped) u_i``, exact for one cable since
   ``u_i`` is radial), iterated; the outward velocity along ``u_i`` is removed so the platform
   slides along the boundary. If the corrected state is still infeasible the previous (feasible)
   position is held with zero velocity.

IK and its Jacobian come from :class:`sam_description.Rigging` (the one implementation): lengths
``l = ik(x)``, feed-forward rates ``ld = ik_jacobian(x) xd``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from sam_description import IkResult, Rigging, SamConfig, load_config

from .errors import AdmittanceConfigError, NonFiniteForceError

#: Newton corrections per step for the cable range (one per cable is enough in practice).
CABLE_CORRECTION_ITERATIONS = 6


def _vec3(x: object) -> np.ndarray:
    a = np.array(x, dtype=float).reshape(-1)
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class AdmittanceConfig:
    """Parameters of :class:`Admittance` (SI units, frame ``hook``)."""

    mass: np.ndarray  #: (3,) diagonal of M_adm [kg]
    damping: np.ndarray  #: (3,) diagonal of D_adm [N s/m]
    dt: float  #: integration step [s]
    max_speed: float  #: platform speed limit [m/s]
    workspace_min: np.ndarray  #: (3,) [m]
    workspace_max: np.ndarray  #: (3,) [m]

    def __post_init__(self) -> None:
        for name in ('mass', 'damping', 'workspace_min', 'workspace_max'):
            try:
                object.__setattr__(self, name, _vec3(getattr(self, name)))
            except (TypeError, ValueError) as exc:
                raise AdmittanceConfigError(name, getattr(self, name), '3 finite numbers') from exc
        self.validate()

    @classmethod
    def from_description(cls, cfg: SamConfig | None = None, *, rate_hz: float = 1000.0,
                         **overrides: object) -> AdmittanceConfig:
        """M_adm, D_adm, speed limit (cable.max_rate) and platform box from sam.yaml."""
        c = cfg if cfg is not None else load_config()
        base: dict[str, object] = {'mass': c.admittance.mass, 'damping': c.admittance.damping,
                                   'dt': 1.0 / rate_hz, 'max_speed': c.cable.max_rate,
                                   'workspace_min': c.platform.workspace_min,
                                   'workspace_max': c.platform.workspace_max}
        base.update(overrides)
        return cls(**base)  # type: ignore[arg-type]

    def validate(self) -> None:
        """Raise :class:`AdmittanceConfigError` naming the first invalid field and its range."""
        for name in ('mass', 'damping'):
            v = getattr(self, name)
            if v.shape != (3,) or not np.all(np.isfinite(v)) or np.any(v <= 0.0):
                raise AdmittanceConfigError(name, v.tolist(), '3 finite numbers > 0')
        for name in ('workspace_min', 'workspace_max'):
            v = getattr(self, name)
            if v.shape != (3,) or not np.all(np.isfinite(v)):
                raise AdmittanceConfigError(name, v.tolist(), '3 finite numbers')
        if np.any(self.workspace_min >= self.workspace_max):
            raise AdmittanceConfigError('workspace_max', self.workspace_max.tolist(),
                                        f'> workspace_min {self.workspace_min.tolist()} on every axis')
        if not (math.isfinite(self.dt) and 0.0 < self.dt <= 0.1):
            raise AdmittanceConfigError('dt', self.dt, 'a step in (0, 0.1] s')
        if not (math.isfinite(self.max_speed) and self.max_speed > 0.0):
            raise AdmittanceConfigError('max_speed', self.max_speed, 'a finite speed > 0 m/s')


@dataclass
class AdmittanceState:
    """The published reference after one step (frame ``hook``)."""

    position: np.ndarray  #: x_p^des [m]
    velocity: np.ndarray  #: xd_p^des [m/s]
    acceleration: np.ndarray  #: xdd_p^des applied over the last step [m/s^2]
    lengths: np.ndarray  #: cable lengths l_i [m], always within the cable range
    length_rates: np.ndarray  #: feed-forward dl_i/dt [m/s]
    clamped: bool = False  #: a limit acted: the reference is the reachable one
    reasons: tuple[str, ...] = field(default=())  #: which limits acted ('speed', 'workspace', 'cable')


class Admittance:
    """Discrete admittance M_adm xdd + D_adm xd = tau_p with speed, box and cable-range limits.

    Args:
        config: :class:`AdmittanceConfig`.
        rigging: rigging kinematics (default ``Rigging.from_config()``).
        x0: initial platform position [m] (default sam.yaml's nominal position); must be feasible.
    """

    def __init__(self, config: AdmittanceConfig | None = None, rigging: Rigging | None = None,
                 x0: np.ndarray | None = None) -> None:
        self.config = config if config is not None else AdmittanceConfig.from_description()
        self.rigging = rigging if rigging is not None else Rigging.from_config()
        c = self.config
        a = c.damping / c.mass
        e = np.exp(-a * c.dt)
        # Exact ZOH coefficients (module doc), precomputed once.
        self._e = e
        self._pos_v = (1.0 - e) / a
        self._inv_d = 1.0 / c.damping
        # The same coefficients and limits as Python floats for the per-step scalar path.
        self._coef = tuple(zip(self._inv_d.tolist(), self._pos_v.tolist(), e.tolist(), strict=True))
        self._box = tuple(zip(c.workspace_min.tolist(), c.workspace_max.tolist(), strict=True))
        self._dt, self._max_speed = c.dt, c.max_speed
        self.frozen = False
        self.reset(load_config().platform.nominal_position if x0 is None else x0)

    def reset(self, x0: np.ndarray) -> AdmittanceState:
        """Restart at rest at ``x0`` [m]; raises CableRangeError/RiggingError if it is infeasible."""
        x = np.array(x0, dtype=float)
        ik = self.rigging.ik(x)
        self.rigging.require_in_range(ik.lengths)
        self.x = x
        self.v = np.zeros(3)
        self.state = AdmittanceState(x.copy(), np.zeros(3), np.zeros(3), ik.lengths, np.zeros(3))
        return self.state

    def hold(self) -> AdmittanceState:
        """Stop: keep the position, zero velocity and acceleration (stale input, winches off)."""
        self.v = np.zeros(3)
        self.state = AdmittanceState(self.x.copy(), np.zeros(3), np.zeros(3), self.state.lengths.copy(),
                                     np.zeros(3), self.state.clamped, self.state.reasons)
        return self.state

    def step(self, tau_p: np.ndarray) -> AdmittanceState:
        """Integrate one step with the force ``tau_p`` [N] (frame ``hook``) held constant.

        Three axes, a 3x3 IK Jacobian: the step runs on Python floats (numpy's per-call overhead
        would be most of its cost); only a cable-range correction takes the array path.
        """
        if type(tau_p) is np.ndarray and tau_p.shape == (3,) and tau_p.dtype == np.float64:
            t = tau_p.tolist()
        else:
            tau = np.asarray(tau_p, dtype=float)
            if tau.shape != (3,):
                raise NonFiniteForceError(tau)
            t = tau.tolist()
        if not (math.isfinite(t[0]) and math.isfinite(t[1]) and math.isfinite(t[2])):
            raise NonFiniteForceError(np.asarray(tau_p, dtype=float))
        dt = self._dt
        x0, x1, x2 = self.x.tolist()
        w0, w1, w2 = self.v.tolist()
        (d0, p0, e0), (d1, p1, e1), (d2, p2, e2) = self._coef
        # exact ZOH (module doc), axis by axis: v_inf = tau / d, dv = v - v_inf
        vi0, vi1, vi2 = t[0] * d0, t[1] * d1, t[2] * d2
        dv0, dv1, dv2 = w0 - vi0, w1 - vi1, w2 - vi2
        x = [x0 + vi0 * dt + dv0 * p0, x1 + vi1 * dt + dv1 * p1, x2 + vi2 * dt + dv2 * p2]
        v = [vi0 + dv0 * e0, vi1 + dv1 * e1, vi2 + dv2 * e2]
        reasons: tuple[str, ...] = ()
        speed = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
        if speed > self._max_speed:
            k = self._max_speed / speed
            v = [v[0] * k, v[1] * k, v[2] * k]
            reasons += ('speed',)
        (lo0, hi0), (lo1, hi1), (lo2, hi2) = box = self._box
        if x[0] < lo0 or x[0] > hi0 or x[1] < lo1 or x[1] > hi1 or x[2] < lo2 or x[2] > hi2:
            for i, (lo, hi) in enumerate(box):
                xi = min(max(x[i], lo), hi)
                x[i] = xi
                if (xi <= lo and v[i] < 0.0) or (xi >= hi and v[i] > 0.0):
                    v[i] = 0.0  # outward velocity zeroed
            reasons += ('workspace',)
        rig = self.rigging
        in_range = False
        if math.isfinite(x[0] + x[1] + x[2]):
            (l0, l1, l2), (u0, u1, u2) = rig.ik_jacobian_single(x[0], x[1], x[2])
            lo, hi = rig.length_min, rig.length_max
            in_range = lo <= l0 <= hi and lo <= l1 <= hi and lo <= l2 <= hi
        if in_range:
            a0, a1, a2 = v
            # one array for the five published vectors (views): x, xd, xdd, l, ld
            out = np.array((*x, a0, a1, a2, (a0 - w0) / dt, (a1 - w1) / dt, (a2 - w2) / dt, l0, l1, l2,
                            u0[0] * a0 + u0[1] * a1 + u0[2] * a2, u1[0] * a0 + u1[1] * a1 + u1[2] * a2,
                            u2[0] * a0 + u2[1] * a1 + u2[2] * a2))
            x_new, v_new, acc, lengths, rates = out[0:3], out[3:6], out[6:9], out[9:12], out[12:15]
        else:
            # the array path: the checked IK, then the cable-range correction if a cable is out
            x_new, v_new = np.array(x), np.array(v)
            ik, J = rig.ik_with_jacobian(x_new)
            if not ik.ok.all():
                x_new, v_new, ik = self._correct_cables(x_new, v_new, ik)
                reasons += ('cable',)
                J = rig.ik_jacobian(x_new)
            rates = J @ v_new
            lengths = ik.lengths
            acc = (v_new - self.v) / dt
        self.x, self.v = x_new, v_new
        self.state = AdmittanceState(x_new, v_new, acc, lengths, rates, bool(reasons), reasons)
        return self.state

    def _correct_cables(self, x: np.ndarray, v: np.ndarray, ik: IkResult) -> tuple[np.ndarray, np.ndarray, IkResult]:
        rig = self.rigging
        for _ in range(CABLE_CORRECTION_ITERATIONS):
            clamped, _ = rig.clamp(ik.lengths)
            excess = ik.lengths - clamped  # > 0 too long, < 0 too short
            J = rig.ik_jacobian(x)
            x = x - excess @ J  # rows u_i: each violating cable corrected along its own direction
            rate = J @ v
            outward = np.sign(excess) * rate > 0.0
            if np.any(outward):
                u = J[outward]
                # remove the outward rate of each violating cable (least squares on their rows)
                v = v - u.T @ np.linalg.lstsq(u @ u.T, rate[outward], rcond=None)[0]
            ik = rig.ik(x)
            if ik.ok:
                return x, v, ik
        return self.x.copy(), np.zeros(3), rig.ik(self.x)
