"""Hierarchical (strict-priority) impedance decoupling: one pure function, :func:`decouple`.

Notation (docs/design.md §7, Dietrich & Ott 2019, Ott et al. 2015). ``n`` generalized velocities,
tasks ``i = 1..k`` with Jacobians ``J_i`` (``m_i x n``), ``sum m_i = n`` (the stack is square).
Dynamically consistent augmented null-space projectors ``N_1 = I``,
``N_i = I - J_a^T (J_a M^-1 J_a^T)^-1 J_a M^-1`` (``J_a = [J_1; ...; J_{i-1}]``) give the
extended Jacobian ``J_bar = [J_1 N_1^T; ...; J_k N_k^T]``, the block-diagonal task inertia
``Lambda = (J_bar M^-1 J_bar^T)^-1`` and
``mu = J_bar^-T (C - M J_bar^-1 dJ_bar) J_bar^-1``.

How it is computed (no explicit projector, one Cholesky, its triangular inverse). Stack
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

The control step needs only ``mu_off v``, not ``mu``. ``Lambda`` is block-diagonal and
``lower(X)`` strictly block-lower, so ``mu_off = Lambda Z Lambda`` with
``Z = (lower(X) - S)_off = lower(S^T) - upper(S)`` (strict block parts): ``Z`` is skew, and
``mu_off v = Lambda (Z (Lambda v))``. The step evaluates it in the coordinates whitened by the
Cholesky factor, ``J^ = R^-1 J`` (``J^ M^-1 J^^T = I``): with ``L^-1 = R_d R^-1`` and
``Lambda = R_d^-T R_d^-1``, every block-diagonal factor cancels, ``mu_off v = R_d^-T Z^ v^`` and
``tau_mu + J_bar^T F = J^^T (Z^ v^ + R_d^T F)`` with ``v^ = J^ qd``, ``v = R_d v^`` and ``Z^``
formed from ``S^ = (K^ - Y^ C) Y^^T`` (``K^ = R^-1 dJ``, ``Y^ = R^-1 J M^-1``; one matrix
product ``[J^T; dJ^T; M^-1 J^T] R^-T`` whitens all three). ``J_bar``, ``Lambda``, ``mu`` and
``lower(X)`` are formed only when asked for (:class:`Decoupling` computes them on first access).

Storage (why transposed). At n = 10 a NumPy call costs its dispatch, not its arithmetic, and an
element-wise operation on a strided view or on operands of mixed memory order takes the slow
iterator (several times the contiguous path). :class:`Decoupler` therefore keeps the whitened blocks
transposed, ``J^^T``, ``K^^T``, ``Y^^T`` as contiguous row blocks of one product, and evaluates
``S^^T = Y^ (K^^T - C^T Y^^T)``, ``U^T = S^^T * lower`` and ``z^ = U^T v^ - U v^`` on them.

Near a singularity of the stack (e.g. ``[J_1; J_com]`` losing rank) ``W`` loses rank: when the
smallest Cholesky pivot ``p`` falls below ``pivot_threshold``, ``lambda2 = regularization *
(1 - p/p0)^2`` is added to the diagonal of ``W`` (damped least squares in the M^-1 metric), which
keeps ``J_bar``, ``Lambda`` and ``tau_mu`` bounded at the price of exact decoupling there.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from itertools import pairwise

import eigenpy
import numpy as np

from .errors import WbcError

# Eigen's LLT and LU (eigenpy, which Pinocchio is built on): at 10x10 a factorisation through
# eigenpy costs a fraction of the LAPACK gufunc's, whose per-call set-up dominates.
_LLT_SUCCESS = eigenpy.ComputationInfo.Success
_EIGENVALUES_ONLY = eigenpy.DecompositionOptions.EigenvaluesOnly


def smallest_singular_value(A: np.ndarray) -> float:
    """sigma_min of a square matrix, as sqrt(lambda_min(A A^T)).

    Eigen's self-adjoint eigensolver on the Gram matrix, the product included, is cheaper at 10x10
    than LAPACK's SVD gufunc (singular values only). Squaring costs
    digits only relative to ``sigma_max``: the absolute error is
    ~1e-16 sigma_max^2 / sigma_min, below 1e-9 for any sigma_min above 1e-6 with ||A|| ~ 1
    (the figure is reported, not acted on).
    """
    lam = eigenpy.SelfAdjointEigenSolver(A.dot(A.T), _EIGENVALUES_ONLY).eigenvalues()[0]
    return math.sqrt(max(lam, 0.0))  # round-off can make lambda_min of a singular A negative (NaN stays NaN)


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
    strict_upper: np.ndarray  #: (n, n) 1 strictly above the diagonal blocks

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
    upper = lower.T.copy()
    for a in (bd, lower, upper):
        a.setflags(write=False)
    off = 1.0 - bd
    off.setflags(write=False)
    ends = np.cumsum((0, *sizes))
    eye = np.eye(n)
    eye.setflags(write=False)
    return TaskLayout(sizes, tuple(slice(int(a), int(b)) for a, b in pairwise(ends)),
                      bd, lower, off, eye, upper)


class Decoupling:
    """Result of :func:`decouple` (all in the stacked task coordinates, priority order).

    Computed in the whitened coordinates of the Cholesky factor ``R`` (module doc): ``J^ = R^-1 J``,
    ``K^ = R^-1 dJ``, ``S^ = R_d^-1 S R_d^-T`` and ``z^ = Z^ v^``. Since ``R_d`` is block-diagonal,
    ``J_bar = R_d J^``, ``S = R_d S^ R_d^T``, ``Z = R_d Z^ R_d^T``, ``Lambda = R_d^-T R_d^-1`` and so
    ``mu_off v = R_d^-T z^`` and ``tau_mu = J^^T z^``: the step needs neither ``Lambda`` nor ``J_bar``.
    ``J^``, ``K^``, ``S^`` are held transposed (module doc, Storage). ``J_bar``, ``Lambda``, ``K``,
    ``S``, ``mu_off_v``, ``mu``, ``lower_X`` and ``tau_mu`` are formed on first access. The arrays
    are owned by this object: a later decoupling does not overwrite them.
    """

    __slots__ = ('_J_bar', '_J_hat_T', '_K', '_K_hat_T', '_Lambda', '_R_d', '_S', '_S_hat_T', '_T_T', '_lower_X',
                 '_mu', '_mu_off_v', '_tau_mu', '_z_hat', 'damping', 'layout', 'min_pivot', 'v')

    def __init__(self, v: np.ndarray, min_pivot: float, damping: float, layout: TaskLayout, R_d: np.ndarray,
                 T_T: np.ndarray, J_hat_T: np.ndarray, K_hat_T: np.ndarray, S_hat_T: np.ndarray,
                 z_hat: np.ndarray) -> None:
        self.v = v  #: (n,) task velocities J_bar qd
        self.min_pivot = min_pivot  #: smallest Cholesky pivot of J M^-1 J^T (before regularisation)
        self.damping = damping  #: lambda^2 added to the diagonal of J M^-1 J^T (0 = exact)
        self.layout = layout
        self._R_d, self._T_T, self._z_hat = R_d, T_T, z_hat  # T_T = R^-T
        self._J_hat_T, self._K_hat_T, self._S_hat_T = J_hat_T, K_hat_T, S_hat_T
        # the derived arrays (J_bar, Lambda, ...) are unset slots until first access

    def extended_velocity(self, xd: np.ndarray) -> np.ndarray:
        """``v_d = J_bar J^-1 xd = L^-1 xd = R_d R^-1 xd`` (n,): the extended task velocities of the
        generalized velocity that moves every task at ``xd`` (n,), the stacked task velocities
        ``J qd_d``. Row block ``i`` is ``xd_i`` minus the part of it the higher-priority tasks'
        motion makes (for the COM task: ``xd_2 - J_2 M^-1 J_1^T Lambda_1 xd_1``); the damping of a
        tracking task acts on ``v - v_d`` (Dietrich & Ott 2019).
        """
        return self._R_d.dot(xd.dot(self._T_T))

    def task_torque(self, F: np.ndarray) -> np.ndarray:
        """``tau_mu + J_bar^T F = J^^T (z^ + R_d^T F)`` (n,) for task forces ``F`` (n,)."""
        return self._J_hat_T.dot(self._z_hat + F.dot(self._R_d))

    @property
    def J_bar(self) -> np.ndarray:
        """(n, n) extended Jacobian ``R_d R^-1 J``."""
        try:
            return self._J_bar
        except AttributeError:
            self._J_bar = self._R_d @ self._J_hat_T.T
            return self._J_bar

    @property
    def Lambda(self) -> np.ndarray:
        """(n, n) block-diagonal task inertia ``T_d^T T_d`` (``T_d = R_d^-1``)."""
        try:
            return self._Lambda
        except AttributeError:
            Td_T = self._T_T * self.layout.block_diag  # (R_d^-1)^T
            self._Lambda = Td_T @ Td_T.T
            return self._Lambda

    @property
    def K(self) -> np.ndarray:
        """(n, n) ``L^-1 dJ`` (for dJ_bar)."""
        try:
            return self._K
        except AttributeError:
            self._K = self._R_d @ self._K_hat_T.T
            return self._K

    @property
    def S(self) -> np.ndarray:
        """(n, n) ``K Y^T - E`` (``X = S + S^T``)."""
        try:
            return self._S
        except AttributeError:
            self._S = self._R_d @ self._S_hat_T.T @ self._R_d.T
            return self._S

    @property
    def mu_off_v(self) -> np.ndarray:
        """(n,) ``mu_off v``, the task-space force of tau_mu (``tau_mu = J_bar^T mu_off v``)."""
        try:
            return self._mu_off_v
        except AttributeError:
            self._mu_off_v = (self._T_T * self.layout.block_diag) @ self._z_hat
            return self._mu_off_v

    @property
    def lower_X(self) -> np.ndarray:
        """(n, n) strictly block-lower part of ``X = L^-1 dW L^-T`` (for dJ_bar)."""
        try:
            return self._lower_X
        except AttributeError:
            self._lower_X = (self.S + self.S.T) * self.layout.strict_lower
            return self._lower_X

    @property
    def mu(self) -> np.ndarray:
        """(n, n) task-space Coriolis/centrifugal matrix ``Lambda (lower(X) - S) Lambda``."""
        try:
            return self._mu
        except AttributeError:
            self._mu = self.Lambda @ (self.lower_X - self.S) @ self.Lambda
            return self._mu

    @property
    def tau_mu(self) -> np.ndarray:
        """(n,) generalized force cancelling the off-diagonal blocks of mu, ``J_bar^T mu_off v = J^^T z^``."""
        try:
            return self._tau_mu
        except AttributeError:
            self._tau_mu = self._J_hat_T @ self._z_hat
            return self._tau_mu

    def J_bar_dot(self) -> np.ndarray:
        """Time derivative of the extended Jacobian, ``K - lower(X) Lambda J_bar`` (n, n)."""
        return self.K - self.lower_X @ self.Lambda @ self.J_bar

    def J_bar_inv(self, M_inv: np.ndarray) -> np.ndarray:
        """``J_bar^-1 = M^-1 J_bar^T Lambda`` (exact when not regularised)."""
        return M_inv @ self.J_bar.T @ self.Lambda


class Decoupler:
    """The decoupling of one task layout with its workspace (what the control step calls).

    The caller writes the task stack into :attr:`J` and :attr:`J_dot` and calls :meth:`decouple`.
    Both are transposed views of one preallocated ``[J^T; dJ^T; M^-1 J^T]`` block (module doc,
    Storage), so that one matrix product whitens all three. Holds an Eigen factorisation object:
    one instance per controller (not shared between threads).
    """

    def __init__(self, layout: TaskLayout) -> None:
        n = layout.n
        self.layout = layout
        self.n = n
        self._B_T = np.zeros((3 * n, n))  # [J^T; dJ^T; M^-1 J^T], each a contiguous row block
        self.J = self._B_T[:n].T  #: (n, n) stacked task Jacobians, priority order (write here)
        self.J_dot = self._B_T[n:2 * n].T  #: (n, n) their time derivatives (write here)
        self.J_T = self._B_T[:n]  #: (n, n) contiguous ``J^T``, the storage :attr:`J` is a view of
        self._MJ_T = self._B_T[2 * n:]
        self._llt = eigenpy.LLT(n)
        self._bd, self._lower, self._eye = layout.block_diag, layout.strict_lower, layout.eye

    def _cholesky(self, W: np.ndarray) -> tuple[np.ndarray | None, float]:
        """Lower Cholesky factor of ``W`` and its smallest pivot squared; (None, 0) if not positive definite."""
        llt = self._llt
        # W is symmetric up to round-off; W.T hands Eigen the triangle LAPACK's potrf reads from
        # W (eigenpy maps the C-ordered array transposed), as numpy.linalg.cholesky would.
        llt.compute(W.T)
        if llt.info() != _LLT_SUCCESS:
            return None, 0.0
        R = llt.matrixL()
        diag = R.diagonal().tolist()
        p = min(diag)
        if not (p > 0.0 and math.isfinite(sum(diag))):  # NaN/Inf in W: Eigen reports success
            return None, 0.0
        return R, p * p

    def decouple(self, M_inv: np.ndarray, C: np.ndarray, qd: np.ndarray, pivot_threshold: float = 1e-5,
                 regularization: float = 1e-4) -> Decoupling:
        """Decoupling of the stack in :attr:`J`, :attr:`J_dot` (see :func:`decouple`).

        ``M_inv`` must be symmetric (it is used as ``M^-T`` too).
        """
        # ndarray.dot throughout: at 10x10 np.dot's dispatch layer, and the @ operator's (a gufunc)
        # more so, cost more than the BLAS product itself
        n, J_T = self.n, self.J_T
        M_inv.dot(J_T, out=self._MJ_T)  # (J M^-1)^T, written in place into the block to whiten
        W = self._MJ_T.T.dot(J_T)  # (J M^-1) J^T: the order of the reference formulas (same round-off)
        damping = 0.0
        R, min_pivot = self._cholesky(W)
        if min_pivot < pivot_threshold:
            damping = regularization * (1.0 - min_pivot / pivot_threshold) ** 2
            R, _ = self._cholesky(W + damping * self._eye)
            if R is None:
                msg = f'J M^-1 J^T is not positive definite even with damping {damping:g}'
                raise HierarchyError(msg)
        # R^-T = W^-1 R (upper triangular; T = R^-1 has the diagonal blocks R_d^-1): two
        # triangular solves on the factorisation already made
        T_T = self._llt.solve(R)
        # whitened stack, transposed (class Decoupling): [J^T; dJ^T; M^-1 J^T] R^-T = [J^^T; K^^T; Y^^T]
        P = self._B_T.dot(T_T)
        J_hat_T, K_hat_T, Y_hat_T = P[:n], P[n:2 * n], P[2 * n:]
        # S^^T = Y^ (K^ - Y^ C)^T, S^ = R_d^-1 (K Y^T - Y C Y^T) R_d^-T
        S_hat_T = Y_hat_T.T.dot(K_hat_T - C.T.dot(Y_hat_T))
        U_T = S_hat_T * self._lower  # upper(S^)^T
        v_hat = qd.dot(J_hat_T)  # J^ qd
        z_hat = U_T.dot(v_hat) - v_hat.dot(U_T)  # Z^ v^ = (U^T - U) v^, Z^ = lower(S^^T) - upper(S^)
        R_d = R * self._bd
        v = R_d.dot(v_hat)  # J_bar qd
        return Decoupling(v, min_pivot, damping, self.layout, R_d, T_T, J_hat_T, K_hat_T, S_hat_T, z_hat)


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
    J, J_dot, M_inv, C = (np.asarray(a, dtype=float) for a in (J, J_dot, M_inv, C))
    if J.shape != (n, n) or J_dot.shape != (n, n) or M_inv.shape != (n, n) or C.shape != (n, n):
        msg = (f'task stack must be square {n}x{n}: J {J.shape}, J_dot {J_dot.shape}, '
               f'M_inv {M_inv.shape}, C {C.shape}')
        raise HierarchyError(msg)
    d = Decoupler(layout)
    d.J[:] = J
    d.J_dot[:] = J_dot
    return d.decouple(M_inv, C, np.asarray(qd, dtype=float), pivot_threshold=pivot_threshold,
                      regularization=regularization)
