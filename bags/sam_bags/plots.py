"""PNG figures of ``sam-analyze`` (matplotlib, Agg backend), after the paper's Figs. 7 and 9.

Each figure has one column per run (``--compare`` puts two runs side by side with shared
y axes, so their magnitudes compare at a glance). Long series are decimated for drawing only
(min/max per bin, so peaks survive); the metrics use every sample.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt
import numpy as np

from .analysis import RunAnalysis

MAX_POINTS = 4000
AXES = ('x', 'y', 'z')
COLORS = ('tab:red', 'tab:green', 'tab:blue')


def decimate(t: np.ndarray, y: np.ndarray, max_points: int = MAX_POINTS) -> tuple[np.ndarray, np.ndarray]:
    """At most ~max_points samples keeping each bin's min and max (in time order)."""
    n = len(t)
    if n <= max_points:
        return t, y
    k = int(np.ceil(n / (max_points // 2)))
    m = (n // k) * k
    tb, yb = t[:m].reshape(-1, k), y[:m].reshape(-1, k)
    i_min, i_max = yb.argmin(axis=1), yb.argmax(axis=1)
    lo, hi = np.minimum(i_min, i_max), np.maximum(i_min, i_max)
    rows = np.arange(len(tb))
    tt = np.stack([tb[rows, lo], tb[rows, hi]], axis=1).ravel()
    yy = np.stack([yb[rows, lo], yb[rows, hi]], axis=1).ravel()
    return np.concatenate([tt, t[m:]]), np.concatenate([yy, y[m:]])


def _line(ax, t, y, **kw) -> None:
    tt, yy = decimate(np.asarray(t), np.asarray(y))
    ax.plot(tt, yy, **kw)


def _missing(ax, what: str) -> None:
    ax.text(0.5, 0.5, f'no {what} in this bag', ha='center', va='center', transform=ax.transAxes, color='0.4')


def _grid(runs: list[RunAnalysis], rows: int, title: str, height: float = 2.3):
    fig, axes = plt.subplots(rows, len(runs), figsize=(3.0 + 6.0 * len(runs), height * rows + 0.8), sharex='col',
                             sharey='row', squeeze=False, constrained_layout=True)
    fig.suptitle(title, fontsize=13)
    for c, r in enumerate(runs):
        axes[0, c].set_title(r.label, fontsize=11, fontweight='bold')
        axes[-1, c].set_xlabel('time [s]')
        for ax in axes[:, c]:
            ax.grid(True, alpha=0.3)
    return fig, axes


def _legends(axes) -> None:
    """One legend per row (every label of every column once), outside the last column."""
    for row in axes:
        seen: dict[str, object] = {}
        for ax in row:
            for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
                seen.setdefault(lab, h)
        if seen:
            row[-1].legend(list(seen.values()), list(seen), loc='upper left', bbox_to_anchor=(1.01, 1.0), fontsize=8,
                           frameon=False)


def fig7(runs: list[RunAnalysis], path: Path) -> Path:
    """EE pose tracking, EE error, platform displacement and COM over time (cf. paper Fig. 7)."""
    fig, axes = _grid(runs, 4, 'End-effector tracking, platform displacement and centre of mass')
    for c, r in enumerate(runs):
        a = axes[:, c]
        if r.ee_pos is not None:
            p0 = r.ee_target[0]  # relative to the first target: x, y, z share one mm scale
            for j in range(3):
                _line(a[0], r.t_ee, (r.ee_pos[:, j] - p0[j]) * 1e3, color=COLORS[j], lw=1.4, label=f'{AXES[j]}')
                _line(a[0], r.t_ee, (r.ee_target[:, j] - p0[j]) * 1e3, color='k', lw=0.9, ls='--',
                      label='targets' if j == 2 else None)
            e_pos = np.linalg.norm(r.ee_error[:, :3], axis=1) * 1e3
            e_rot = np.degrees(np.linalg.norm(r.ee_error[:, 3:], axis=1))
            _line(a[1], r.t_ee, e_pos, color='tab:purple', lw=1.2, label='position |p| [mm]')
            _line(a[1], r.t_ee, e_rot, color='tab:orange', lw=1.2, label='orientation |θ| [deg]')
        else:
            _missing(a[0], '/sam/wbc/state')
            _missing(a[1], '/sam/wbc/state')
        for j in range(3):
            _line(a[2], r.t_platform, r.displacement[:, j] * 1e3, color=COLORS[j], lw=1.2, label=f'Δ{AXES[j]}_p')
        if r.com is not None:
            for j in range(2):
                _line(a[3], r.t_com, r.com[:, j] * 1e3, color=COLORS[j], lw=1.2, label=f'{AXES[j]}_com')
            a[3].axhline(0.0, color='k', lw=0.8, alpha=0.6)
        else:
            _missing(a[3], '/sam/arm/joint_states')
    axes[0, 0].set_ylabel('EE position in hook\nfrom first target [mm]')
    axes[1, 0].set_ylabel('EE error\n|p| [mm], |θ| [deg]')
    axes[2, 0].set_ylabel('platform displacement\n(FK of cables) [mm]')
    axes[3, 0].set_ylabel('horizontal COM\nw.r.t. hook A [mm]')
    _legends(axes)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def fig9(runs: list[RunAnalysis], path: Path) -> Path:
    """Platform following the admittance command per axis, horizontal COM, tilt (cf. paper Fig. 9)."""
    fig, axes = _grid(runs, 5, 'Platform vs admittance reference, horizontal COM, platform tilt', height=2.0)
    for c, r in enumerate(runs):
        a = axes[:, c]
        x0 = r.x_p[0]
        for j in range(3):
            _line(a[j], r.t_platform, (r.x_p[:, j] - x0[j]) * 1e3, color=COLORS[j], lw=1.4,
                  label=f'{AXES[j]}_p (FK of measured cables)')
            if r.x_ref is not None:
                _line(a[j], r.t_platform, (r.x_ref[:, j] - x0[j]) * 1e3, color='k', lw=1.0, ls='--',
                      label=f'{AXES[j]}_p^des (admittance)')
        if r.x_ref is None:
            a[0].text(0.02, 0.9, 'no /sam/platform/reference', transform=a[0].transAxes, color='0.4', fontsize=8)
        if r.com is not None:
            for j in range(2):
                _line(a[3], r.t_com, r.com[:, j] * 1e3, color=COLORS[j], lw=1.2, label=f'{AXES[j]}_com (model)')
        if r.com_gt is not None:
            for j in range(2):
                _line(a[3], r.t_gt, r.com_gt[:, j] * 1e3, color=COLORS[j], lw=0.9, ls=':',
                      label=f'{AXES[j]}_com (ground truth)')
        if r.com is None and r.com_gt is None:
            _missing(a[3], 'arm joint states')
        a[3].axhline(0.0, color='k', lw=0.8, alpha=0.6)
        if r.tilt_imu is not None:
            _line(a[4], r.t_imu, np.degrees(r.tilt_imu), color='tab:purple', lw=1.2, label='IMU')
        if r.tilt_gt is not None:
            _line(a[4], r.t_gt, np.degrees(r.tilt_gt), color='tab:gray', lw=1.0, ls='--', label='ground truth')
        if r.tilt_imu is None and r.tilt_gt is None:
            _missing(a[4], '/sam/platform/imu')
    for j in range(3):
        axes[j, 0].set_ylabel(f'platform {AXES[j]}\nfrom start [mm]')
    axes[3, 0].set_ylabel('horizontal COM\nw.r.t. hook A [mm]')
    axes[4, 0].set_ylabel('platform tilt [deg]')
    _legends(axes)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_figures(runs: list[RunAnalysis], out_dir: Path) -> list[Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    return [fig7(runs, out_dir / 'fig7_tracking_platform_com.png'),
            fig9(runs, out_dir / 'fig9_admittance_com_tilt.png')]
