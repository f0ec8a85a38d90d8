"""The assembled in-process loop reproduces the paper's qualitative results (IV-C, IV-D).

Settling time is counted from the start of control (t = 1 s): the time after which the
pitch stays within +-2.5 deg of the 30 deg target, for at least the final 1 s of the
record (``capsule_cosim.harness.run.metrics.settling_time``).
"""

from __future__ import annotations

import math

import pytest
from capsule_cosim.components.closed_loop import MANEUVERS, paper_config, run_closed_loop
from capsule_cosim.harness.run.metrics import settling_time

TARGET = math.radians(30.0)
BAND = math.radians(2.5)
STOP = 20.0


def settle(strategy: str, maneuver: str) -> float | None:
    cfg = paper_config(strategy, maneuver)
    out = run_closed_loop(cfg, stop_time=STOP)
    return settling_time(out["time"], out["theta"], TARGET, BAND, cfg.controller.control_start_s)


@pytest.fixture(scope="module")
def results() -> dict[tuple[str, str], float | None]:
    return {
        (s, m): settle(s, m)
        for m in MANEUVERS
        for s in ("onoff", "mpc_cam30", "mpc_cam5", "mpc_ekf_cam1")
    }


@pytest.mark.parametrize("maneuver", list(MANEUVERS))
def test_mpc_with_camera_30hz_settles_in_2_to_6_s(results, maneuver: str) -> None:  # type: ignore[no-untyped-def]
    st = results[("mpc_cam30", maneuver)]
    assert st is not None and 2.0 <= st <= 6.0, st


@pytest.mark.parametrize("maneuver", list(MANEUVERS))
def test_ekf_with_camera_1hz_settles_0_to_3_s_after_camera_30hz(results, maneuver: str) -> None:  # type: ignore[no-untyped-def]
    st30 = results[("mpc_cam30", maneuver)]
    st = results[("mpc_ekf_cam1", maneuver)]
    assert st is not None and st30 is not None
    assert 0.0 <= st - st30 <= 3.0, (st, st30)


@pytest.mark.parametrize("maneuver", list(MANEUVERS))
def test_onoff_takes_more_than_15_s(results, maneuver: str) -> None:  # type: ignore[no-untyped-def]
    st = results[("onoff", maneuver)]
    assert st is None or st > 15.0, st


@pytest.mark.parametrize("maneuver", list(MANEUVERS))
def test_camera_5hz_does_not_settle_within_20_s(results, maneuver: str) -> None:  # type: ignore[no-untyped-def]
    assert results[("mpc_cam5", maneuver)] is None


def test_same_seeds_same_bits() -> None:
    a = run_closed_loop(paper_config("mpc_ekf_cam1", "0to30"), stop_time=3.0)
    b = run_closed_loop(paper_config("mpc_ekf_cam1", "0to30"), stop_time=3.0)
    for key in a:
        assert a[key].tobytes() == b[key].tobytes()
