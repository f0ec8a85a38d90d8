"""trajectory.png of a run (matplotlib, Agg backend); separate from producing results."""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from capsule_cosim.components.parameters import SETTLING_BAND_DEG


def plot_trajectory(
    data: Mapping[str, np.ndarray],
    path: Path,
    title: str,
    ref: float | None = None,
    band_deg: float = SETTLING_BAND_DEG,
) -> Path:
    """Pitch (true, estimate, camera) and coil currents against time.

    Parameters
    ----------
    data : mapping
        Recorded series (s, rad, A).
    path : Path
        PNG to write.
    title : str
        Figure title.
    ref : float or None
        Target, rad (drawn with the settling band).
    band_deg : float
        Settling band half-width, deg.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = data["time"]
    fig, (ax1, ax2) = plt.subplots(2, 1, sharex=True, figsize=(8, 6), constrained_layout=True)
    for key, label, style in (
        ("plant.theta", "theta (true)", "-"),
        ("estimator.theta_hat", "theta_hat", "--"),
        ("camera.theta_cam", "theta_cam (held)", ":"),
    ):
        if key in data:
            ax1.plot(t, np.degrees(data[key]), style, label=label, lw=1.2)
    if ref is not None:
        r = math.degrees(ref)
        ax1.axhspan(r - band_deg, r + band_deg, color="0.85", label=f"target +-{band_deg} deg")
    ax1.set_ylabel("pitch [deg]")
    ax1.legend(loc="best", fontsize=8)
    ax1.set_title(title)
    for j in range(1, 5):
        key = f"driver.i{j}"
        if key in data:
            ax2.plot(t, data[key], label=f"i{j}", lw=1.0)
    ax2.set_ylabel("coil current [A]")
    ax2.set_xlabel("time [s]")
    ax2.legend(loc="best", fontsize=8, ncol=4)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
