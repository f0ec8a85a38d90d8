"""Each bad scenario input stops before simulating with one message and exit status 2."""

from __future__ import annotations

import shutil
import zipfile
from collections.abc import Callable
from pathlib import Path

import pytest

from capsule_cosim.harness.cli.main import main
from capsule_cosim.harness.scenarios.catalogue import paper_scenario
from capsule_cosim.harness.ssp import SSD_NAME, write_sources

NAME = "mpc_cam30_0to30"


@pytest.fixture(scope="module")
def good(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("good") / NAME
    write_sources(paper_scenario(NAME), d)
    return d


def _copy(good: Path, tmp: Path, edit: Callable[[str], str]) -> Path:
    d = tmp / NAME
    shutil.copytree(good, d)
    ssd = d / SSD_NAME
    text = ssd.read_text()
    new = edit(text)
    assert new != text, "the edit must change the file"
    ssd.write_text(new)
    return d


def _run(
    path: Path, tmp: Path, capsys: pytest.CaptureFixture[str], backend: str = "inprocess"
) -> str:
    rc = main(
        ["run", str(path), "--backend", backend, "--out", str(tmp / "out"), "--stop-time", "0.01"]
    )
    err = capsys.readouterr().err.strip()
    assert rc == 2, err
    assert len(err.splitlines()) == 1
    assert not (tmp / "out" / "results.csv").exists()  # stopped before simulating
    return err


CASES: list[tuple[str, Callable[[str], str], tuple[str, ...]]] = [
    (
        "malformed",
        lambda s: s.replace("</ssd:Connections>", "</ssd:Connection>", 1),
        ("malformed XML",),
    ),
    (
        "schema",
        lambda s: s.replace('version="1.0"', 'versio="1.0"', 1),
        ("invalid against the SSP 1.0 schema",),
    ),
    (
        "unknown-connector",
        lambda s: s.replace('endConnector="gyro"', 'endConnector="gyrox"'),
        ("component estimator", "connector 'gyrox'", "unknown connector"),
    ),
    (
        "type",
        lambda s: s.replace(
            '<ssd:Connector name="frame" kind="output">\n            <ssc:Integer/>',
            '<ssd:Connector name="frame" kind="output">\n            <ssc:Real/>',
        ),
        ("component camera", "connector frame", "type mismatch"),
    ),
    (
        "causality",
        lambda s: s.replace(
            '<ssd:Connector name="theta_hat" kind="output">',
            '<ssd:Connector name="theta_hat" kind="input">',
        ),
        ("component estimator", "connector theta_hat", "causality mismatch"),
    ),
    (
        "unconnected-input",
        lambda s: s.replace(
            '<ssd:Connection startElement="plant" startConnector="omega" '
            'endElement="imu" endConnector="omega"/>',
            "",
        ),
        ("component imu", "connector omega", "neither connected nor given a start value"),
    ),
    (
        "zero-rate",
        lambda s: s.replace('<osp:StepSizeHint value="0.02"/>', '<osp:StepSizeHint value="0"/>', 1),
        ("component imu", "StepSizeHint", "not positive"),
    ),
    (
        "off-grid-rate",
        lambda s: s.replace(
            '<osp:StepSizeHint value="0.02"/>', '<osp:StepSizeHint value="0.0205"/>', 1
        ),
        ("component imu", "StepSizeHint", "unrepresentable"),
    ),
    (
        "irrational-rate",
        lambda s: s.replace(
            '<osp:StepSizeHint value="0.02"/>', '<osp:StepSizeHint value="0.0314159265358979"/>', 1
        ),
        ("component imu", "StepSizeHint", "not representable"),
    ),
]


@pytest.mark.parametrize(("case", "edit", "needles"), CASES, ids=[c[0] for c in CASES])
def test_bad_ssd(
    case: str,
    edit: Callable[[str], str],
    needles: tuple[str, ...],
    good: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    d = _copy(good, tmp_path, edit)
    err = _run(d, tmp_path, capsys)
    assert SSD_NAME in err
    for n in needles:
        assert n in err


def _zip(src: Path, archive: Path, extra: dict[str, bytes]) -> Path:
    with zipfile.ZipFile(archive, "w") as zf:
        for p in sorted(src.rglob("*")):
            if p.is_file():
                zf.write(p, p.relative_to(src).as_posix())
        for name, data in extra.items():
            zf.writestr(name, data)
    return archive


@pytest.mark.parametrize(
    ("member", "needle"), [("../evil.txt", "zip-slip"), ("/tmp/evil.txt", "absolute path")]
)
def test_archive_member_outside(
    member: str, needle: str, good: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    archive = _zip(good, tmp_path / f"{NAME}.ssp", {member: b"x"})
    err = _run(archive, tmp_path, capsys)
    assert str(archive) in err and needle in err and member in err
    assert not (tmp_path.parent / "evil.txt").exists()


def test_missing_fmu(good: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    archive = _zip(good, tmp_path / f"{NAME}.ssp", {})
    err = _run(archive, tmp_path, capsys, backend="fmu")
    assert str(archive) in err and "component imu" in err
    assert "FMU resources/Imu.fmu is missing from the archive" in err


def test_a_source_folder_on_the_fmu_backend_names_the_backend_it_runs_on(
    good: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    err = _run(good, tmp_path, capsys, backend="fmu")
    assert "component imu: FMU resources/Imu.fmu is missing" in err
    assert "(a source folder without FMUs runs with --backend inprocess)" in err


def test_unknown_scenario_name(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["run", "no_such_scenario", "--out", str(tmp_path)])
    assert rc == 2 and "unknown scenario 'no_such_scenario'" in capsys.readouterr().err


def test_a_name_beside_a_folder_spelt_the_same_is_the_name(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    # The same command gives the same run wherever it is typed: an earlier run's
    # `--out NAME` in the working folder does not turn NAME into that folder.
    monkeypatch.chdir(tmp_path)
    args = ["run", NAME, "--backend", "inprocess", "--stop-time", "0.1", "--no-plot"]
    assert main([*args, "--out", NAME]) == 0
    first = (tmp_path / NAME / "results.csv").read_bytes()
    assert main([*args, "--out", NAME]) == 0, capsys.readouterr().err
    assert (tmp_path / NAME / "results.csv").read_bytes() == first
    capsys.readouterr()
    assert main(["run", f"./{NAME}", "--backend", "inprocess", "--out", "other"]) == 2
    assert capsys.readouterr().err.strip().endswith(f"file {NAME}: no {SSD_NAME}")


SSV_CASES: list[tuple[str, Callable[[str], str], tuple[str, ...]]] = [
    (
        "malformed",
        lambda s: s.replace("</ssv:Parameters>", "</ssv:Parameter>", 1),
        ("resources/plant.ssv", "malformed XML"),
    ),
    (
        "schema",
        lambda s: s.replace('version="1.0"', 'versio="1.0"', 1),
        ("resources/plant.ssv", "invalid against the SSP 1.0 schema"),
    ),
    (
        "unknown-parameter",
        lambda s: s.replace('<ssv:Parameter name="alpha"', '<ssv:Parameter name="alphax"', 1),
        ("resources/plant.ssv", "component plant", "parameter alphax", "no variable"),
    ),
]


@pytest.mark.parametrize(("case", "edit", "needles"), SSV_CASES, ids=[c[0] for c in SSV_CASES])
def test_bad_ssv(
    case: str,
    edit: Callable[[str], str],
    needles: tuple[str, ...],
    good: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    d = tmp_path / NAME
    shutil.copytree(good, d)
    ssv = d / "resources" / "plant.ssv"
    text = ssv.read_text()
    new = edit(text)
    assert new != text, "the edit must change the file"
    ssv.write_text(new)
    err = _run(d, tmp_path, capsys)
    for n in needles:
        assert n in err


def test_missing_parameter_set(
    good: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    d = _copy(good, tmp_path, lambda s: s.replace("resources/plant.ssv", "resources/nope.ssv"))
    err = _run(d, tmp_path, capsys)
    assert "component plant" in err and "parameter set resources/nope.ssv is missing" in err
