"""Stability map: the lifted loop's verdict and margins over MPC rate x camera hold rate."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

from capsule_cosim.components.parameters import CameraOnlyParams, EkfParams
from capsule_cosim.harness.analysis.cells import map_cells
from capsule_cosim.harness.analysis.lifted_loop import lifted_loop
from capsule_cosim.harness.analysis.loop_case import ESTIMATORS, LoopCase
from capsule_cosim.harness.analysis.tables import (
    MAP_DELAY_SEARCH_S,
    lifted_columns,
    margin_columns,
)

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


def map_row(
    estimator: str,
    mpc_rate_hz: float,
    camera_rate_hz: float,
    base: LoopCase | None = None,
    margins: bool = True,
    max_delay_s: float = MAP_DELAY_SEARCH_S,
) -> dict[str, float | str | bool]:
    """One row of ``stability_map.csv`` (see :func:`stability_map`)."""
    case = map_case(estimator, mpc_rate_hz, camera_rate_hz, base)
    lf = lifted_loop(case)
    row: dict[str, float | str | bool] = {
        "mpc_rate_hz": mpc_rate_hz,
        "camera_rate_hz": camera_rate_hz,
        "estimator": estimator,
        **lifted_columns(lf),
    }
    if margins:
        row.update(margin_columns(case, lf, max_delay_s))
    return row


def _row(args: tuple[str, float, float, LoopCase | None, bool, float]) -> dict[str, object]:
    return dict(map_row(*args))


def stability_map(
    mpc_rates: Sequence[float] = DEFAULT_MPC_RATES,
    camera_rates: Sequence[float] = DEFAULT_CAMERA_RATES,
    estimators: Sequence[str] = ESTIMATORS,
    base: LoopCase | None = None,
    margins: bool = True,
    max_delay_s: float = MAP_DELAY_SEARCH_S,
    jobs: int = 1,
) -> list[dict[str, object]]:
    """Rows of ``stability_map.csv``: the lifted loop over MPC rate x camera rate.

    ``spectral_radius`` is per MPC period (``rho_L^(T_s/T_L)``); ``stable`` is rho < 1.
    With ``margins`` each row also has the columns of :func:`margin_columns` (delay
    margins searched up to ``max_delay_s``, s). ``jobs`` > 1 computes the cells in that
    many processes.
    """
    cells = [
        (est, float(fm), float(fc), base, margins, max_delay_s)
        for est in estimators
        for fm in mpc_rates
        for fc in camera_rates
    ]
    return map_cells(_row, cells, jobs)
