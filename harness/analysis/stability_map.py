"""Stability map: the lifted loop's verdict over MPC rate x camera hold rate, per estimator."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

from capsule_cosim.components.parameters import CameraOnlyParams, EkfParams
from capsule_cosim.harness.analysis.lifted_loop import lifted_loop
from capsule_cosim.harness.analysis.loop_case import ESTIMATORS, LoopCase

DEFAULT_MPC_RATES = (2.0, 3.0, 4.0, 5.0, 6.0, 8.0, 10.0, 12.5, 15.0, 20.0, 25.0)
"""MPC rates 1/T_s of the map, Hz."""
DEFAULT_CAMERA_RATES = (1.0, 2.0, 3.0, 5.0, 6.0, 10.0, 15.0, 30.0)
"""Camera hold rates of the map, Hz."""


def map_case(
    estimator: str, mpc_rate_hz: float, camera_rate_hz: float, base: LoopCase | None = None
) -> LoopCase:
    """The loop with the given estimator, MPC rate and camera hold rate (defaults otherwise)."""
    base = base or LoopCase()
    est: CameraOnlyParams | EkfParams
    if estimator == "ekf":
        est = (
            base.estimator
            if isinstance(base.estimator, EkfParams)
            else EkfParams(theta0=base.estimator.theta0)
        )
    elif estimator == "camera_only":
        est = (
            base.estimator
            if isinstance(base.estimator, CameraOnlyParams)
            else CameraOnlyParams(theta0=base.estimator.theta0)
        )
    else:
        raise ValueError(f"unknown estimator {estimator!r}; expected one of {ESTIMATORS}")
    return replace(
        base,
        mpc=replace(base.mpc, rate_hz=mpc_rate_hz),
        camera=replace(base.camera, hold_rate_hz=camera_rate_hz),
        estimator=est,
    )


def stability_map(
    mpc_rates: Sequence[float] = DEFAULT_MPC_RATES,
    camera_rates: Sequence[float] = DEFAULT_CAMERA_RATES,
    estimators: Sequence[str] = ESTIMATORS,
    base: LoopCase | None = None,
) -> list[dict[str, float | str | bool]]:
    """Rows of ``stability_map.csv``: the lifted loop over MPC rate x camera rate.

    ``spectral_radius`` is per MPC period (``rho_L^(T_s/T_L)``); ``stable`` is rho < 1.
    """
    rows: list[dict[str, float | str | bool]] = []
    for est in estimators:
        for fm in mpc_rates:
            for fc in camera_rates:
                lf = lifted_loop(map_case(est, fm, fc, base))
                rows.append(
                    {
                        "mpc_rate_hz": fm,
                        "camera_rate_hz": fc,
                        "estimator": est,
                        "spectral_radius": lf.spectral_radius_per_sample,
                        "stable": lf.stable,
                        "period_s": lf.period,
                        "growth_rate_1_s": lf.growth_rate,
                    }
                )
    return rows
