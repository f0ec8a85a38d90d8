"""Committed scenario sources equal the generated ones; every archive reads in FMPy."""

from __future__ import annotations

from pathlib import Path

import pytest
from capsule_cosim.harness import workspace
from capsule_cosim.harness.scenarios.catalogue import SCENARIO_NAMES, paper_scenario
from capsule_cosim.harness.ssp import load_scenario, pack, source_files
from capsule_cosim.harness.workspace import SCENARIO_SOURCES as SCENARIO_DIR


@pytest.mark.parametrize("name", SCENARIO_NAMES)
def test_committed_sources_equal_generated(name: str) -> None:
    """After a recalibration: ``capsule-cosim build --regenerate-sources``."""
    files = source_files(paper_scenario(name))
    folder = SCENARIO_DIR / name
    on_disk = {p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.is_file()}
    assert on_disk == set(files)
    for member, data in files.items():
        assert (folder / member).read_bytes() == data, f"{name}/{member} is stale"


def test_every_archive_validates_with_fmpy(tmp_path: Path) -> None:
    from capsule_cosim.harness.fmu.build import build_fmus
    from fmpy.ssp.ssd import read_ssd

    build_fmus(workspace.fmu_dir())
    for name in SCENARIO_NAMES:
        archive = pack(SCENARIO_DIR / name, tmp_path / f"{name}.ssp", workspace.fmu_dir())
        ssd = read_ssd(str(archive))
        assert [c.name for c in ssd.system.elements] == [
            "imu",
            "camera",
            "estimator",
            "controller",
            "driver",
            "plant",
        ]
        loaded = load_scenario(archive, backend="fmu")
        assert loaded.scenario.base_step == paper_scenario(name).base_step
        loaded.cleanup()
