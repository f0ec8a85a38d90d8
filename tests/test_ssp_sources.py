"""Committed scenario sources equal the generated ones; every archive reads in FMPy."""

from __future__ import annotations

import dataclasses
import shutil
import zipfile
from pathlib import Path

import pytest

from capsule_cosim.harness import workspace
from capsule_cosim.harness.cli.main import main
from capsule_cosim.harness.master import UserError, to_fraction
from capsule_cosim.harness.scenarios.catalogue import SCENARIO_NAMES, paper_scenario
from capsule_cosim.harness.scenarios.resolve import pack_checked
from capsule_cosim.harness.ssp import (
    SsdDocument,
    load_scenario,
    pack,
    read_ssp,
    source_files,
    write_sources,
)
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
    from fmpy.ssp.ssd import read_ssd

    from capsule_cosim.harness.fmu.build import build_fmus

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


def test_an_archive_depends_on_its_contents_alone(tmp_path: Path) -> None:
    # Packed again after its files were touched (a rebuild that rewrote equal FMUs, a
    # fresh checkout), an archive keeps its bytes: a sweep then sees no change.
    import os

    from capsule_cosim.harness.fmu.build import build_fmus

    build_fmus(workspace.fmu_dir())
    folder, fmus = tmp_path / "s", tmp_path / "fmus"
    write_sources(paper_scenario("mpc_cam30_0to30"), folder)
    shutil.copytree(workspace.fmu_dir(), fmus)
    first = pack(folder, tmp_path / "a.ssp", fmus).read_bytes()
    for path in [*folder.rglob("*"), *fmus.iterdir()]:
        os.utime(path, (1.7e9, 1.7e9))
    assert pack(folder, tmp_path / "b.ssp", fmus).read_bytes() == first
    with zipfile.ZipFile(tmp_path / "b.ssp") as zf:
        assert {i.date_time for i in zf.infolist()} == {(1980, 1, 1, 0, 0, 0)}


def _without_paths(doc: SsdDocument) -> SsdDocument:
    """The document with the file paths (which name the folder or archive) blanked."""
    comps = tuple(
        dataclasses.replace(
            c, parameter_sets=tuple(dataclasses.replace(p, label="") for p in c.parameter_sets)
        )
        for c in doc.components
    )
    return dataclasses.replace(doc, label="", components=comps)


def test_reader_reads_what_the_writer_wrote(tmp_path: Path) -> None:
    from capsule_cosim.harness.bench.libcosim import osp_step_hints
    from capsule_cosim.harness.fmu.build import build_fmus

    name = "mpc_ekf_cam1_90to30"
    s = paper_scenario(name)
    folder = tmp_path / name
    write_sources(s, folder)
    build_fmus(workspace.fmu_dir())
    archive = pack(folder, tmp_path / f"{name}.ssp", workspace.fmu_dir())
    doc = read_ssp(folder)
    assert _without_paths(doc) == _without_paths(read_ssp(archive))
    assert doc.name == s.name and to_fraction(doc.base_step or "") == s.base_step
    assert to_fraction(doc.stop_time or "") == s.stop_time
    for read, spec in zip(doc.components, s.components, strict=True):
        assert (read.name, read.source) == (spec.name, spec.source)
        assert to_fraction(read.step_size_hint or "") == spec.step
        assert [(k.name, k.kind, k.type) for k in read.connectors] == [
            (k.name, k.kind, k.type) for k in spec.connectors
        ]
        values = [(p.name, p.value) for ssv in read.parameter_sets for p in ssv.parameters]
        assert values == list(spec.parameters)
    assert doc.master is not None and doc.master.records == s.recorded
    base, hints = osp_step_hints(archive)
    assert base == float(s.base_step)
    assert hints == {c.name: float(c.step) for c in s.components}


@pytest.mark.parametrize(
    ("argv", "option", "what"),
    [
        (["build", "--regenerate-sources"], "--regenerate-sources", "ssp_scenarios/"),
        (["reproduce", "--regenerate-sources"], "--regenerate-sources", "ssp_scenarios/"),
        (["build", "--doc"], "--doc", "docs/interface.md"),
    ],
)
def test_an_installed_package_keeps_its_sources(
    argv: list[str],
    option: str,
    what: str,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    """In a wheel the sources are site-packages: the options that rewrite them refuse
    before anything is built or written."""
    monkeypatch.setattr(workspace, "is_checkout", lambda root=workspace.SOURCE_ROOT: False)
    before = {p: p.stat().st_mtime_ns for p in SCENARIO_DIR.rglob("*") if p.is_file()}
    assert main([*argv, *(["--out", str(tmp_path / "r")] if argv[0] == "reproduce" else [])]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""  # no FMU built (from a wheel's empty cache, seconds of them)
    err = captured.err.strip().splitlines()
    assert err == [
        f"capsule-cosim {argv[0]}: error: {option} rewrites {what} of a source checkout; "
        "this is an installed package"
    ]
    assert {p: p.stat().st_mtime_ns for p in SCENARIO_DIR.rglob("*") if p.is_file()} == before
    assert not (tmp_path / "r").exists()


def test_a_refused_archive_is_not_written_and_an_old_one_stays(tmp_path: Path) -> None:
    """An FMU without a binary for this platform fails the archive's load check: the
    archive keeps its old content, and no half-written file is left beside it."""
    from capsule_cosim.harness.fmu.build import build_fmus

    fmus = tmp_path / "fmus"
    shutil.copytree(build_fmus(workspace.fmu_dir())["MpcController"].parent, fmus)
    plain = fmus / "MpcController.fmu"
    stripped = tmp_path / "stripped.fmu"
    with zipfile.ZipFile(plain) as src, zipfile.ZipFile(stripped, "w") as dst:
        for item in src.infolist():
            if not item.filename.startswith("binaries/"):
                dst.writestr(item, src.read(item))
    stripped.replace(plain)
    archive = tmp_path / "out" / "mpc_cam30_0to30.ssp"
    archive.parent.mkdir()
    archive.write_bytes(b"the archive of an earlier build")
    with pytest.raises(UserError) as refused:
        pack_checked(SCENARIO_DIR / "mpc_cam30_0to30", archive, fmus)
    text = str(refused.value)
    assert text.startswith(f"file {archive}/SystemStructure.ssd: component controller: ")
    assert "has no binary for this platform" in text
    assert text.endswith("(mpc_cam30_0to30.ssp not written)")
    assert archive.read_bytes() == b"the archive of an earlier build"
    assert sorted(p.name for p in archive.parent.iterdir()) == ["mpc_cam30_0to30.ssp"]


PRIVATE_COPY = """
import sys, tempfile
from pathlib import Path
from capsule_cosim.harness.scenarios import resolve as r

def stale_inputs(backend, names, log):
    # what prepare_inputs returns when the committed sources are stale: the run's
    # archive in a private folder of generated scenarios
    tmp = tempfile.TemporaryDirectory(prefix="capsule-cosim-sources-", dir=sys.argv[1])
    archive = Path(tmp.name) / f"{names[0]}.ssp"
    archive.write_bytes(b"archive")
    return r.Inputs(sources={names[0]: archive}, tmp=tmp)

r.prepare_inputs = stale_inputs
tempfile.tempdir = sys.argv[1]
path = r.resolve("mpc_cam30_0to30", "fmu", log=print)
print(path, path.read_bytes().decode())
"""
"""A process that resolves a scenario name whose sources are stale, in a temporary folder."""


def test_the_private_copy_of_a_resolved_scenario_goes_with_the_process(tmp_path: Path) -> None:
    import subprocess
    import sys

    proc = subprocess.run(
        [sys.executable, "-c", PRIVATE_COPY, str(tmp_path)], capture_output=True, text=True
    )
    assert proc.returncode == 0, proc.stderr
    path, content = proc.stdout.split()
    assert Path(path).parent.parent == tmp_path and content == "archive"
    assert list(tmp_path.iterdir()) == []  # the copy and the generated sources are gone
