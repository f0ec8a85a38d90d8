"""Figures of the linear analysis (matplotlib, Agg backend): pole map, Bode plot, stability map."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import control
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from capsule_cosim.harness.analysis.linearise import OperatingPoint


def plot_pole_map(points: Sequence[OperatingPoint], path: Path) -> Path:
    """Open-loop poles of the pitch pair across theta0 (colour), per mode, and i0(theta0).

    Parameters
    ----------
    points : sequence of OperatingPoint
        Operating points (both modes).
    path : Path
        PNG to write.
    """
    modes = sorted({p.mode for p in points})
    fig, axes = plt.subplots(2, len(modes), figsize=(5.5 * len(modes), 8.5), squeeze=False)
    for c, mode in enumerate(modes):
        # |i0| > 2 A (near the sign change of the pattern's moment) would swamp the scale
        pts = [p for p in points if p.mode == mode and abs(p.i0) <= 2.0]
        th = np.array([math.degrees(p.theta0) for p in pts])
        ax = axes[0, c]
        for p, t in zip(pts, th, strict=True):
            pair = np.sort_complex(np.linalg.eigvals(p.sys.A[:2, :2]))
            ax.scatter(pair.real, pair.imag, c=[t, t], cmap="viridis", vmin=0, vmax=90, s=14)
        sc = ax.scatter([], [], c=[], cmap="viridis", vmin=0, vmax=90)
        fig.colorbar(sc, ax=ax, label="theta0 (deg)")
        ax.axvline(0.0, color="k", lw=0.6)
        ax.set_xlabel("Re s (1/s)")
        ax.set_ylabel("Im s (rad/s)")
        ax.set_title(f"{mode}: pitch poles, |i0| <= 2 A (driver pole omitted)", fontsize=10)
        ax.grid(alpha=0.3)
        ax = axes[1, c]
        i0 = np.array([p.i0 for p in pts])
        ax.plot(th, i0, "o-", ms=3, label="i0 (A)")
        ax.axhspan(-1.0, 1.0, color="g", alpha=0.08, label="|i0| <= 1 A")
        ax.set_ylim(-2.5, 2.5)
        ax.set_xlabel("theta0 (deg)")
        ax.set_ylabel("i0 (A)")
        ax2 = ax.twinx()
        ax2.plot(th, [p.wn for p in pts], "r.-", ms=3, label="wn (rad/s)")
        ax2.plot(th, [p.growth_rate for p in pts], "m--", lw=1, label="growth rate (1/s)")
        ax2.set_ylabel("wn (rad/s), growth rate (1/s)")
        ax.set_title(f"{mode}: equilibrium current, wn and growth rate")
        h1, l1 = ax.get_legend_handles_labels()
        h2, l2 = ax2.get_legend_handles_labels()
        ax.legend(h1 + h2, l1 + l2, fontsize=8, loc="upper left")
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_bode(
    loops: dict[str, control.StateSpace],
    margins: dict[str, tuple[float, float, float, float]],
    path: Path,
) -> Path:
    """Bode plot of the loops broken at the plant input (discrete, up to Nyquist).

    Parameters
    ----------
    loops : dict of str to control.StateSpace
        Label -> loop transfer L(z).
    margins : dict of str to tuple
        Label -> (gm, pm_deg, w_gain, w_phase) from :func:`confirmed_margins`.
    path : Path
        PNG to write.
    """
    fig, (am, ap) = plt.subplots(2, 1, figsize=(8, 7), sharex=True)
    for label, L in loops.items():
        w_nyq = math.pi / L.dt
        w = np.logspace(-1, math.log10(w_nyq * 0.999), 600)
        resp = control.frequency_response(L, w)
        mag = np.abs(np.asarray(resp.complex).reshape(-1))
        ph = np.degrees(np.unwrap(np.angle(np.asarray(resp.complex).reshape(-1))))
        (line,) = am.semilogx(w, 20 * np.log10(mag), label=label)
        ap.semilogx(w, ph, color=line.get_color())
        gm, _pm, wcg, wcp = margins[label]
        if math.isfinite(wcp) and wcp > 0:
            am.plot([wcp], [0.0], "o", color=line.get_color())
        if math.isfinite(wcg) and wcg > 0 and math.isfinite(gm) and gm > 0:
            am.plot([wcg], [-20 * math.log10(gm)], "s", color=line.get_color())
    am.axhline(0.0, color="k", lw=0.6)
    am.set_ylabel("|L| (dB)")
    am.legend(fontsize=8)
    am.grid(alpha=0.3, which="both")
    ap.set_ylabel("phase L (deg)")
    ap.set_xlabel("omega (rad/s)")
    ap.grid(alpha=0.3, which="both")
    am.set_title("Loop broken at the plant input, theta_ref = 30 deg (o: |L| = 1, s: phase -180)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_stability_map(
    rows: Sequence[dict[str, float | str | bool]],
    path: Path,
    marks: Sequence[tuple[str, float, float, str]] = (),
) -> Path:
    """Heat map of the spectral radius per MPC period over MPC rate x camera rate.

    Parameters
    ----------
    rows : sequence of dict
        Rows of ``stability_map.csv``.
    path : Path
        PNG to write.
    marks : sequence of (estimator, mpc_rate_hz, camera_rate_hz, label)
        Cases to annotate (the paper's).
    """
    ests = list(dict.fromkeys(str(r["estimator"]) for r in rows))
    fig, axes = plt.subplots(1, len(ests), figsize=(6.2 * len(ests), 5), squeeze=False)
    for c, est in enumerate(ests):
        sub = [r for r in rows if r["estimator"] == est]
        fm = sorted({float(r["mpc_rate_hz"]) for r in sub})
        fc = sorted({float(r["camera_rate_hz"]) for r in sub})
        Z = np.full((len(fm), len(fc)), np.nan)
        for r in sub:
            Z[fm.index(float(r["mpc_rate_hz"])), fc.index(float(r["camera_rate_hz"]))] = float(
                r["spectral_radius"]
            )
        ax = axes[0, c]
        im = ax.imshow(
            Z,
            origin="lower",
            cmap="RdYlGn_r",
            vmin=0.6,
            vmax=1.4,
            aspect="auto",
            interpolation="nearest",
        )
        for a in range(len(fm)):
            for b in range(len(fc)):
                v = Z[a, b]
                ax.text(
                    b,
                    a,
                    f"{v:.2f}" if v < 1 else f"{v:.2f}\nU",
                    ha="center",
                    va="center",
                    fontsize=6,
                )
        ax.set_xticks(range(len(fc)), [f"{v:g}" for v in fc])
        ax.set_yticks(range(len(fm)), [f"{v:g}" for v in fm])
        ax.set_xlabel("camera hold rate (Hz)")
        ax.set_ylabel("MPC rate (Hz)")
        ax.set_title(f"{est}: spectral radius per T_s (U: unstable)")
        for e, m, cam, label in marks:
            if e == est and m in fm and cam in fc:
                ax.add_patch(
                    plt.Rectangle(
                        (fc.index(cam) - 0.5, fm.index(m) - 0.5), 1, 1, fill=False, ec="b", lw=2
                    )
                )
                ax.annotate(
                    label, (fc.index(cam), fm.index(m) + 0.45), color="b", fontsize=7, ha="center"
                )
        fig.colorbar(im, ax=ax)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
