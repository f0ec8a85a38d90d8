"""Other engines on the same archive: Jacobi exchange here equals libcosim; verdicts agree.

libcosim and FMPy's SSP simulator both exchange Jacobi-style. This master with
``exchange="jacobi"`` must reproduce libcosim's pitch up to the control start (to
1e-9 deg), and every engine must give the same verdict on each of the eight paper
scenarios, and settling times within 1 s of each other.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from capsule_cosim.components.closed_loop import paper_config
from capsule_cosim.harness import workspace
from capsule_cosim.harness.robustness.engines import ENGINES, pitch_record, settling_of
from capsule_cosim.harness.scenarios.catalogue import SCENARIO_NAMES, scenario_from_config
from capsule_cosim.harness.scenarios.resolve import pack_checked, resolve
from capsule_cosim.harness.ssp.writer import write_sources

pytest.importorskip("libcosimpy")

pytestmark = [pytest.mark.slow, pytest.mark.long]
STOP_S = 20.0
CONTROL_START_S = 1.0


@pytest.fixture(scope="module")
def archives() -> dict[str, object]:
    return {n: resolve(n, "fmu", log=lambda _: None) for n in SCENARIO_NAMES}


def test_jacobi_equals_libcosim_up_to_control_start(archives: dict[str, object]) -> None:
    t_j, th_j = pitch_record(archives["mpc_cam30_0to30"], "jacobi", 2.0)  # type: ignore[arg-type]
    t_l, th_l = pitch_record(archives["mpc_cam30_0to30"], "libcosim", 2.0)  # type: ignore[arg-type]
    keep = t_l <= CONTROL_START_S + 1e-9
    on_grid = np.interp(t_l[keep], t_j, th_j)
    assert keep.sum() > 900
    assert np.max(np.abs(np.degrees(on_grid - th_l[keep]))) <= 1e-9


@pytest.mark.parametrize("name", SCENARIO_NAMES)
def test_every_engine_gives_the_same_verdict(archives: dict[str, object], name: str) -> None:
    times = {e: settling_of(archives[name], e, STOP_S) for e in ENGINES}  # type: ignore[arg-type]
    verdicts = {ts is None for ts in times.values()}
    assert len(verdicts) == 1, times
    settled = [ts for ts in times.values() if ts is not None]
    assert not settled or max(settled) - min(settled) <= 1.0, times


def test_a_ramped_command_settles_alike_in_every_engine(
    archives: dict[str, object], tmp_path: Path
) -> None:
    """An archive written with the command ramp (its controller stepped at 1 ms) keeps
    the ramp in every engine: 40 deg at 6 Hz, which the held staircase does not settle
    (``archives`` builds the FMUs)."""
    cfg = paper_config("mpc_cam30", "0to30", theta_ref=math.radians(40.0))
    ctl = dataclasses.replace(cfg.controller, rate_hz=6.0, command_ramp=1)
    scenario = scenario_from_config("ramp", dataclasses.replace(cfg, controller=ctl), "ramp")
    write_sources(scenario, tmp_path / "ramp")
    archive = pack_checked(tmp_path / "ramp", tmp_path / "ramp.ssp", workspace.fmu_dir())
    times = {e: settling_of(archive, e, STOP_S) for e in ENGINES}
    assert all(ts is not None and 2.0 <= ts <= 6.0 for ts in times.values()), times
    assert max(times.values()) - min(times.values()) <= 0.1, times  # type: ignore[type-var,operator]
