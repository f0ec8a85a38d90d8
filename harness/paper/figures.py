"""Figures of the reproduction report (matplotlib figures drawn off-screen, no display).

* :func:`plot_maneuver` – the four strategies' pitch for one maneuver, in the manner
  of the paper's Figs. 8 (0 -> 30 deg) and 9 (90 -> 30 deg): the +-2.5 deg band about
  the target and the t = 1 s control start;
* :func:`plot_currents` – the coil currents of every scenario;
* :func:`plot_estimate` – EKF estimate against the true pitch with the held camera
  samples marked, and the estimation error with its 2-sigma band.

Inputs are the recorded series of :mod:`capsule_cosim.harness.run.assemble` (s, rad, A) keyed by
strategy (and maneuver); all angles are drawn in degrees.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from capsule_cosim.harness.run.metrics import SETTLING_BAND_DEG

COLORS = {
    "onoff": "#7f7f7f",
    "mpc_cam30": "#1f77b4",
    "mpc_cam5": "#ff7f0e",
    "mpc_ekf_cam1": "#2ca02c",
}
"""One colour per strategy, the same in every figure."""
DPI = 110


def _decorate_pitch(
    ax: Axes, ref_deg: float, band_deg: float, t0: float, preact: tuple[float, float] | None
) -> None:
    """Settling band, target line, control start and pre-actuation window."""
    ax.axhspan(
        ref_deg - band_deg,
        ref_deg + band_deg,
        color="0.88",
        zorder=0,
        label=f"target ±{band_deg:g} deg",
    )
    ax.axhline(ref_deg, color="0.55", lw=0.8, ls="--", zorder=1)
    ax.axvline(t0, color="k", lw=0.9, ls=":", zorder=1, label=f"control start t = {t0:g} s")
    if preact is not None and preact[1] > preact[0]:
        ax.axvspan(*preact, color="#f4d4d4", zorder=0, label="pre-actuation")


def plot_maneuver(
    runs: Mapping[str, Mapping[str, np.ndarray]],
    path: Path,
    title: str,
    labels: Mapping[str, str],
    ref: float,
    control_start: float,
    band_deg: float = SETTLING_BAND_DEG,
    preact: tuple[float, float] | None = None,
) -> Path:
    """Pitch of the four strategies for one maneuver (paper Figs. 8, 9).

    Parameters
    ----------
    runs : mapping
        strategy -> recorded series (``time``, ``plant.theta``).
    path : Path
        PNG to write.
    title : str
        Figure title.
    labels : mapping
        strategy -> legend label.
    ref : float
        Target, rad.
    control_start : float
        Control start, s.
    band_deg : float
        Settling band half-width, deg.
    preact : tuple of float or None
        Pre-actuation window, s.
    """
    fig = Figure(figsize=(9.0, 5.0), layout="constrained")
    ax = fig.subplots()
    _decorate_pitch(ax, math.degrees(ref), band_deg, control_start, preact)
    for strategy, data in runs.items():
        ax.plot(
            data["time"],
            np.degrees(data["plant.theta"]),
            color=COLORS.get(strategy),
            lw=1.3,
            label=labels.get(strategy, strategy),
        )
    ax.set_xlabel("time [s]")
    ax.set_ylabel("pitch θ [deg]")
    ax.set_ylim(-3, 95)
    ax.set_xlim(0, max(float(d["time"][-1]) for d in runs.values()) if runs else 1.0)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    fig.legend(loc="outside lower center", fontsize=8, ncol=4)
    fig.savefig(path, dpi=DPI)
    return path


def plot_currents(
    runs: Mapping[tuple[str, str], Mapping[str, np.ndarray]],
    path: Path,
    strategies: Sequence[str],
    maneuvers: Sequence[str],
    labels: Mapping[str, str],
    control_start: float,
) -> Path:
    """Coil currents i1..i4 of every scenario: one row per strategy, one column per maneuver.

    Parameters
    ----------
    runs : mapping
        (strategy, maneuver) -> recorded series (``time``, ``driver.i1`` .. ``driver.i4``).
    path : Path
        PNG to write.
    strategies, maneuvers : sequence of str
        Row and column order.
    labels : mapping
        strategy or maneuver -> label.
    control_start : float
        Control start, s.
    """
    fig = Figure(figsize=(10.0, 2.0 * len(strategies) + 0.8), layout="constrained")
    axes = fig.subplots(len(strategies), len(maneuvers), sharex=True, sharey=True, squeeze=False)
    for i, s in enumerate(strategies):
        for j, m in enumerate(maneuvers):
            ax = axes[i][j]
            data = runs.get((s, m))
            if data is not None:
                for k in range(1, 5):
                    key = f"driver.i{k}"
                    if key in data:
                        ax.plot(
                            data["time"],
                            data[key],
                            lw=1.4 if k in (1, 2) else 0.9,
                            ls=("-", "-", "--", "--")[k - 1],
                            label=f"i{k}",
                        )
            ax.axvline(control_start, color="k", lw=0.8, ls=":")
            ax.grid(alpha=0.3)
            ax.set_title(f"{labels.get(s, s)}, {labels.get(m, m)}", fontsize=9)
            if j == 0:
                ax.set_ylabel("current [A]")
            if i == len(strategies) - 1:
                ax.set_xlabel("time [s]")
    if axes[0][0].get_legend_handles_labels()[0]:
        axes[0][0].legend(loc="upper right", fontsize=7, ncol=4)
    fig.savefig(path, dpi=DPI)
    return path


def camera_samples(data: Mapping[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Times and values at which a new held camera sample appears (``camera.frame`` steps).

    Returns
    -------
    tuple of ndarray
        Times, s, and pitch values, rad.
    """
    t, frame, cam = data["time"], data["camera.frame"], data["camera.theta_cam"]
    new = np.nonzero(np.diff(frame) != 0)[0] + 1
    return t[new], cam[new]


def plot_estimate(
    runs: Mapping[str, Mapping[str, np.ndarray]],
    path: Path,
    title: str,
    labels: Mapping[str, str],
    ref: float,
    control_start: float,
    band_deg: float = SETTLING_BAND_DEG,
) -> Path:
    """Estimate against truth with the camera samples, and the estimation error.

    Parameters
    ----------
    runs : mapping
        maneuver -> recorded series (``time``, ``plant.theta``, ``estimator.theta_hat``,
        ``estimator.var_theta``, ``camera.theta_cam``, ``camera.frame``).
    path : Path
        PNG to write.
    title : str
        Figure title.
    labels : mapping
        maneuver -> label.
    ref : float
        Target, rad.
    control_start : float
        Control start, s.
    band_deg : float
        Settling band half-width, deg.
    """
    n = max(len(runs), 1)  # an empty pair of axes when no run is given
    fig = Figure(figsize=(9.0, 3.9 * n), layout="constrained")
    axes = fig.subplots(
        2 * n, 1, sharex=True, squeeze=False, gridspec_kw={"height_ratios": [3, 1.3] * n}
    )
    for i, (maneuver, data) in enumerate(runs.items()):
        ax, ax_err = axes[2 * i][0], axes[2 * i + 1][0]
        t = data["time"]
        _decorate_pitch(ax, math.degrees(ref), band_deg, control_start, None)
        ax.plot(t, np.degrees(data["plant.theta"]), color="k", lw=1.2, label="θ (true)")
        ax.plot(
            t,
            np.degrees(data["estimator.theta_hat"]),
            color=COLORS["mpc_ekf_cam1"],
            lw=1.2,
            label="θ̂ (EKF)",
        )
        ts, vs = camera_samples(data)
        ax.plot(
            ts,
            np.degrees(vs),
            ls="none",
            marker="o",
            ms=5,
            mfc="none",
            color="#d62728",
            label="camera sample (held, 1 Hz)",
        )
        ax.set_ylabel("pitch [deg]")
        ax.set_ylim(-3, 95)
        ax.grid(alpha=0.3)
        ax.set_title(f"{title}: {labels.get(maneuver, maneuver)}", fontsize=10)
        ax.legend(loc="upper right", fontsize=8, ncol=2)
        err = np.degrees(data["estimator.theta_hat"] - data["plant.theta"])
        ax_err.plot(t, err, color=COLORS["mpc_ekf_cam1"], lw=1.0, label="θ̂ - θ")
        if "estimator.var_theta" in data:
            sig = 2.0 * np.degrees(np.sqrt(np.maximum(data["estimator.var_theta"], 0.0)))
            ax_err.fill_between(t, -sig, sig, color="0.85", label="±2σ (filter)")
        ax_err.axhline(0.0, color="0.5", lw=0.7)
        for tc in ts:
            ax_err.axvline(tc, color="#d62728", lw=0.4, alpha=0.5)
        ax_err.set_ylabel("error [deg]")
        ax_err.grid(alpha=0.3)
        ax_err.legend(loc="upper right", fontsize=7, ncol=2)
    axes[-1][0].set_xlabel("time [s]")
    fig.savefig(path, dpi=DPI)
    return path
