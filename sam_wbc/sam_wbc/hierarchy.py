"""Hierarchical (strict-priority) impedance decoupling: one pure function, :func:`decouple`.

Notation (DESIGN §7, Dietrich & Ott 2019, Ott et al. 2015). ``n`` generalized velocities,
tasks ``i = 1..k`` with Jacobians ``J_i`` (``m_i x n``), ``sum m_i = n`` (the stack is square).
Dynamically consistent augmented null-space projectors ``N_1 = I``,
``N_i = I - J_a^T (J_a M^-1 J_a^T)^-1 J_a M^-1`` (``J_a = [J_1; ...; J_{i-1}]``) give the
extended Jacobian ``J_bar = [J_1 N_1^T; ...; J_k N_k^T]``, the block-diagonal task inertia
``Lambda = (J_bar M^-1 J_bar^T)^-1`` and
``mu = J_bar^-T (C - M J_bar^-1 dJ_bar) J_bar^-1``.

How it is computed (no explicit projector, one Cholesky, one triangular inverse). Stack
``J = [J_1; ...; J_k]`` and ``W = J M^-1 J^T``. Row ``i`` of ``J_bar`` is ``J_i`` minus its
M^-1-orthogonal projection on the rows of the higher-priority tasks, i.e. a block Gram-Schmidt
in the M^-1 metric, which is the block LDL^T factorisation ``W = L D L^T`` (``L`` unit block
lower-triangular): ``J_bar = L^-1 J`` and ``J_bar M^-1 J_bar^T = D``, so ``Lambda = D^-1``.
From the scalar Cholesky ``W = R R^T``: ``L = R R_d^-1`` with ``R_d`` the diagonal blocks of
``R``, hence ``L^-1 = R_d R^-1`` and ``Lambda = T_d^T T_d`` with ``T = R^-1`` (``T_d`` its
diagonal blocks, which are ``R_d^-1``). ``J_bar^-1 = M^-1 J_bar^T Lambda`` (no inverse needed).

Time derivative. With ``K = L^-1 dJ``, ``Y = J_bar M^-1`` and ``E = Y C Y^T``,
``X = L^-1 dW L^-T = K Y^T + Y K^T - E - E^T`` (``dM = C + C^T``). Since
``X = S D + dD + D S^T`` with ``S = L^-1 dL`` strictly block-lower, ``S = lower(X) Lambda`` and
``dJ_bar = K - S J_bar``. Substituting in ``mu`` gives the cheap closed form
``mu = Lambda (E - K Y^T + lower(X)) Lambda``.

Control law: ``tau = J_bar^T (mu_off J_bar qd) + J_bar^T F`` (+ gravity, added by the caller),
``mu_off`` being ``mu`` with its diagonal blocks zeroed: it cancels the inter-task Coriolis
coupling, so the closed loop is ``Lambda_i dv_i + mu_ii v_i = F_i`` per task with
``v = J_bar qd``. ``mu + mu^T = dLambda`` (block-diagonal), so ``mu_off`` is skew-symmetric and
``qd^T tau_mu = 0``: the decoupling does no work. ``J_bar^T F = sum_i N_i J_i^T F_i``.

Near a singularity of the stack (e.g. ``[J_1; J_com]`` losing rank) ``W`` loses rank: when the
smallest Cholesky pivot ``p`` falls below ``pivot_threshold``, ``lambda2 = regularization *
(1 - p/p0)^2`` is added to the diagonal of ``W`` (damped least squares in the M^-1 metric), which
keeps ``J_bar``, ``Lambda`` and ``tau_mu`` bounded at the price of exact decoupling there.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from itertools import pairwise

import numpy as np

from .errors import WbcError

try:
    # NumPy's own LAPACK gufuncs (what numpy.linalg.cholesky/solve call): without the Python
    # wrapper they cost ~2 us instead of ~8 us at 10x10, a third of the decoupling's budget.
    # Failures are detected from the result (NaN), not from exceptions.
    from numpy.linalg import _umath_linalg as _lapack
except ImportError:  # pragma: no cover - a NumPy without the private module: public API
    _lapack = None


def _cholesky(W: np.ndarray) -> np.ndarray | None:
    """Lower Cholesky factor of ``W``, or None if it is not (numerically) positive definite."""
    if _lapack is None:  # pragma: no cover
        try:
            return np.linalg.cholesky(W)
        except np.linalg.LinAlgError:
            return None
    with np.errstate(invalid='ignore'):
        R = _lapack.cholesky_lo(W, signature='d->d')
    return R if R[0, 0] == R[0, 0] else None  # LAPACK failure -> all NaN


def _inverse(A: np.ndarray) -> np.ndarray:
    if _lapack is None:  # pragma: no cover
        return np.linalg.inv(A)
    return _lapack.inv(A, signature='d->d')


def smallest_singular_value(A: np.ndarray) -> float:
    """sigma_min of a square matrix (singular values only, no U, V)."""
    if _lapack is None:  # pragma: no cover
        return float(np.linalg.svd(A, compute_uv=False)[-1])
    return float(_lapack.svd(A, signature='d->d')[-1])


class HierarchyError(WbcError):
    """The task stack cannot be decoupled (not square, or not positive definite even regularised)."""


@dataclass(frozen=True)
class TaskLayout:
    """Row blocks of the task stack and the masks the decoupling needs (cached per layout)."""

    sizes: tuple[int, ...]
    slices: tuple[slice, ...]
    block_diag: np.ndarray  #: (n, n) 1 inside diagonal blocks
    strict_lower: np.ndarray  #: (n, n) 1 strictly below the diagonal blocks
    off_diag: np.ndarray  #: (n, n) 1 outside the diagonal blocks
    eye: np.ndarray  #: (n, n) identity

    @property
    def n(self) -> int:
        return sum(self.sizes)


@lru_cache(maxsize=16)
def task_layout(sizes: tuple[int, ...]) -> TaskLayout:
    """Masks for a stack of tasks with row counts ``sizes`` (priority order)."""
    n = sum(sizes)
    owner = np.repeat(np.arange(len(sizes)), sizes)
    bd = (owner[:, None] == owner[None, :]).astype(float)
    lower = (owner[:, None] > owner[None, :]).astype(float)
    for a in (bd, lower):
        a.setflags(write=False)
    off = 1.0 - bd
    off.setflags(write=False)
    ends = np.cumsum((0, *sizes))
    eye = np.eye(n)
    eye.setflags(write=False)
    return TaskLayout(sizes, tuple(slice(int(a), int(b)) for a, b in pairwise(ends)),
                      bd, lower, off, eye)


@dataclass
class Decoupling:
    """Result of :func:`decouple` (all in the stacked task coordinates, priority order)."""

    J_bar: np.ndarray  #: (n, n) extended Jacobian
    Lambda: np.ndarray  #: (n, n) block-diagonal task inertia
    mu: np.ndarray  #: (n, n) task-space Coriolis/centrifugal matrix
    v: np.ndarray  #: (n,) task velocities J_bar qd
    tau_mu: np.ndarray  #: (n,) generalized force cancelling the off-diagonal blocks of mu
    min_pivot: float  #: smallest Cholesky pivot of J M^-1 J^T (before regularisation)
    damping: float  #: lambda^2 added to the diagonal of J M^-1 J^T (0 = exact)
    K: np.ndarray  #: (n, n) L^-1 dJ (for dJ_bar)
    lower_X: np.ndarray  #: (n, n) strictly block-lower part of L^-1 dW L^-T (for dJ_bar)

    def J_bar_dot(self) -> np.ndarray:
        """Time derivative of the extended Jacobian, ``K - lower(X) Lambda J_bar`` (n, n)."""
        return self.K - self.lower_X @ self.Lambda @ self.J_bar

    def J_bar_inv(self, M_inv: np.ndarray) -> np.ndarray:
        """``J_bar^-1 = M^-1 J_bar^T Lambda`` (exact when not regularised)."""
        return M_inv @ self.J_bar.T @ self.Lambda


def decouple(J: np.ndarray, J_dot: np.ndarray, M_inv: np.ndarray, C: np.ndarray, qd: np.ndarray,
             layout: TaskLayout, *, pivot_threshold: float = 1e-5,
             regularization: float = 1e-4) -> Decoupling:
    """Extended Jacobian, task inertia, mu and tau_mu of a square task stack (see module doc).

    Args:
        J: (n, n) stacked task Jacobians, priority order, row blocks ``layout.sizes``.
        J_dot: (n, n) their time derivatives.
        M_inv: (n, n) inverse of the (symmetric) inertia matrix the closed loop is designed on.
        C: (n, n) Coriolis matrix of that inertia with ``dM = C + C^T``.
        qd: (n,) generalized velocities.
        layout: :func:`task_layout` of the stack.
        pivot_threshold, regularization: damping near singularities (module doc).

    Raises:
        HierarchyError: the stack is not square or ``J M^-1 J^T`` is not positive definite
            even after the maximal damping.
    """
    n = layout.n
    if J.shape != (n, n) or J_dot.shape != (n, n) or M_inv.shape != (n, n) or C.shape != (n, n):
        msg = (f'task stack must be square {n}x{n}: J {J.shape}, J_dot {J_dot.shape}, '
               f'M_inv {M_inv.shape}, C {C.shape}')
        raise HierarchyError(msg)
    JM = J @ M_inv
    W = JM @ J.T
    damping = 0.0
    R = _cholesky(W)
    min_pivot = 0.0 if R is None else float(R.diagonal().min()) ** 2
    if min_pivot < pivot_threshold:
        damping = regularization * (1.0 - min_pivot / pivot_threshold) ** 2
        R = _cholesky(W + damping * layout.eye)
        if R is None:
            msg = f'J M^-1 J^T is not positive definite even with damping {damping:g}'
            raise HierarchyError(msg)
    T = _inverse(R)  # R^-1, lower triangular; its diagonal blocks are R_d^-1
    L_inv = (R * layout.block_diag) @ T
    J_bar = L_inv @ J
    K = L_inv @ J_dot
    Td = T * layout.block_diag
    Lam = Td.T @ Td
    Y = J_bar @ M_inv
    E = Y @ C @ Y.T
    S = K @ Y.T - E  # X = S + S^T
    lower_X = (S + S.T) * layout.strict_lower
    mu = Lam @ (lower_X - S) @ Lam
    v = J_bar @ qd
    tau_mu = J_bar.T @ ((mu * layout.off_diag) @ v)
    return Decoupling(J_bar, Lam, mu, v, tau_mu, min_pivot, damping, K, lower_X)
