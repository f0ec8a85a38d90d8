"""Values, units, events and recording of a scenario are refused at load when bad.

Each bad input stops ``capsule-cosim run`` before any step with one line naming the
file and the culprit and exit status 2, on the in-process backend (a source folder)
and, where the model's description decides, on the FMU backend (an archive).
"""

from __future__ import annotations

import io
import shutil
import zipfile
from pathlib import Path

import pytest

from capsule_cosim.harness import workspace
from capsule_cosim.harness.cli.main import main
from capsule_cosim.harness.scenarios.catalogue import paper_scenario
from capsule_cosim.harness.ssp import SSD_NAME, load_scenario, pack, write_sources

NAME = "mpc_cam30_0to30"
LAST_RECORD = '<cc:Record variable="driver.i4"/>'
IMU_HINT = '<osp:StepSizeHint value="0.02"/>'
THETA0 = '<ssv:Parameter name="theta0">\n      <ssv:Real value="0.0"/>'


def _event(time: str, action: str, variable: str, value: str | None = None) -> str:
    given = "" if value is None else f' value="{value}"'
    return f'<cc:Event time="{time}" action="{action}" variable="{variable}"{given}/>'


def _after_records(*elements: str) -> tuple[str, str, str]:
    return (SSD_NAME, LAST_RECORD, LAST_RECORD + "".join(elements))


Edit = tuple[str, str, str]
"""(file of the scenario, text in it, its replacement)."""

CASES: list[tuple[str, Edit, tuple[str, ...]]] = [
    (
        "set-fixed-parameter",
        _after_records(_event("1.0", "set", "plant.alpha", "2")),
        (
            f"{SSD_NAME}: event at t = 1.0 s sets plant.alpha, a fixed parameter "
            "(set writes an unconnected input or a tunable parameter)",
        ),
    ),
    (
        "connector-twice",
        (
            SSD_NAME,
            '<ssd:Connector name="omega" kind="input">',
            '<ssd:Connector name="omega" kind="input"><ssc:Real/></ssd:Connector>'
            '<ssd:Connector name="omega" kind="input">',
        ),
        (f"{SSD_NAME}: component imu: connector omega is declared twice",),
    ),
    (
        "ssv-unit-deg",
        ("resources/plant.ssv", THETA0, THETA0.replace('value="0.0"', 'value="1.2" unit="deg"')),
        (
            "resources/plant.ssv: component plant: parameter theta0: value given in deg, "
            "the variable's unit is rad",
        ),
    ),
    (
        "ssv-unit-ms",
        (
            "resources/camera.ssv",
            '<ssv:Parameter name="latency_s">\n      <ssv:Real value="0.0"/>',
            '<ssv:Parameter name="latency_s">\n      <ssv:Real value="1" unit="ms"/>',
        ),
        (
            "resources/camera.ssv: component camera: parameter latency_s: value given in ms, "
            "the variable's unit is s",
        ),
    ),
    (
        "connector-unit",
        (
            SSD_NAME,
            '<ssd:Connector name="theta" kind="input">\n            <ssc:Real/>',
            '<ssd:Connector name="theta" kind="input">\n            <ssc:Real unit="deg"/>',
        ),
        (
            f"{SSD_NAME}: component camera: connector theta: declared in deg, the variable's unit is rad",
        ),
    ),
    (
        "connection-units",
        (
            SSD_NAME,
            'startElement="plant" startConnector="theta" endElement="camera"',
            'startElement="plant" startConnector="omega" endElement="camera"',
        ),
        (
            f"{SSD_NAME}: connection plant.omega -> camera.theta: unit mismatch: "
            "plant.omega is in rad/s, camera.theta is in rad",
        ),
    ),
    (
        "recorded-twice",
        _after_records('<cc:Record variable="plant.theta"/>'),
        (f"{SSD_NAME}: plant.theta is recorded twice",),
    ),
    (
        "event-nan",
        _after_records(_event("1.0", "set", "controller.theta_ref", "nan")),
        (f"{SSD_NAME}: event at t = 1.0 s sets controller.theta_ref: value 'nan' is not finite",),
    ),
    (
        "event-overflow",
        _after_records(_event("1.0", "set", "controller.theta_ref", "1e400")),
        (f"{SSD_NAME}: event at t = 1.0 s sets controller.theta_ref: value '1e400' is not finite",),
    ),
    (
        "event-integer",
        _after_records(_event("1.5", "override", "camera.frame", "1.5")),
        (f"{SSD_NAME}: event at t = 1.5 s overrides camera.frame: value '1.5' is not an Integer",),
    ),
    (
        "event-integer-range",
        _after_records(_event("1.5", "override", "camera.frame", "1e10")),
        ("event at t = 1.5 s overrides camera.frame: value '1e10' is outside an FMI Integer",),
    ),
    (
        "event-after-stop",
        _after_records(_event("25", "set", "controller.theta_ref", "0.5")),
        (
            f"{SSD_NAME}: event at t = 25.0 s on controller.theta_ref: after the stop time "
            "(20.0 s); it would never happen",
        ),
    ),
    (
        "record-step-longer-than-run",
        (SSD_NAME, 'recordStep="0.001"', 'recordStep="100"'),
        (f"{SSD_NAME}: recordStep 100 s is longer than the run (20.0 s)",),
    ),
    (
        "step-hint-without-value",
        (SSD_NAME, IMU_HINT, "<osp:StepSizeHint/>"),
        (f"{SSD_NAME}: component imu: StepSizeHint has no value",),
    ),
    (
        "step-hint-longer-than-run",
        (SSD_NAME, IMU_HINT, '<osp:StepSizeHint value="100"/>'),
        (f"{SSD_NAME}: component imu: StepSizeHint 100 s is longer than the run (20.0 s)",),
    ),
    (
        "base-step-without-value",
        (SSD_NAME, '<osp:FixedStepAlgorithm baseStepSize="0.001"/>', "<osp:FixedStepAlgorithm/>"),
        (f"{SSD_NAME}: DefaultExperiment: FixedStepAlgorithm has no baseStepSize",),
    ),
    (
        "connection-transformation",
        (
            SSD_NAME,
            '<ssd:Connection startElement="plant" startConnector="omega" endElement="imu" '
            'endConnector="omega"/>',
            '<ssd:Connection startElement="plant" startConnector="omega" endElement="imu" '
            'endConnector="omega"><ssc:LinearTransformation factor="2.0" offset="0.0"/>'
            "</ssd:Connection>",
        ),
        (
            f"{SSD_NAME}: connection plant.omega -> imu.omega: a LinearTransformation is "
            "not supported (values are passed unchanged)",
        ),
    ),
]
FMU_CASES = ("set-fixed-parameter", "ssv-unit-deg", "connector-unit", "connection-units")
"""The cases the FMU's model description decides, run on the FMU backend too."""


@pytest.fixture(scope="module")
def good(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("good") / NAME
    write_sources(paper_scenario(NAME), d)
    return d


@pytest.fixture(scope="module")
def fmus() -> Path:
    from capsule_cosim.harness.fmu.build import build_fmus

    build_fmus(workspace.fmu_dir())
    return workspace.fmu_dir()


def _copy(good: Path, tmp: Path, edit: Edit) -> Path:
    d = tmp / NAME
    shutil.copytree(good, d)
    member, old, new = edit
    text = (d / member).read_text()
    assert text.count(old) >= 1, f"{member}: the edit must change the file"
    (d / member).write_text(text.replace(old, new, 1))
    return d


def _refused(path: Path, backend: str, tmp: Path, capsys: pytest.CaptureFixture[str]) -> str:
    out = tmp / "out"
    rc = main(["run", str(path), "--backend", backend, "--out", str(out), "--stop-time", "2"])
    err = capsys.readouterr().err.strip()
    assert rc == 2, err
    assert len(err.splitlines()) == 1, err
    assert "Traceback" not in err
    assert not (out / "results.csv").exists()  # refused at load, before any step
    return err


@pytest.mark.parametrize(("case", "edit", "needles"), CASES, ids=[c[0] for c in CASES])
def test_refused_in_process(
    case: str,
    edit: Edit,
    needles: tuple[str, ...],
    good: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    err = _refused(_copy(good, tmp_path, edit), "inprocess", tmp_path, capsys)
    for n in needles:
        assert n in err


@pytest.mark.parametrize(
    ("case", "edit", "needles"),
    [c for c in CASES if c[0] in FMU_CASES],
    ids=[c[0] for c in CASES if c[0] in FMU_CASES],
)
def test_refused_on_fmus(
    case: str,
    edit: Edit,
    needles: tuple[str, ...],
    good: Path,
    fmus: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    d = _copy(good, tmp_path / "src", edit)
    archive = pack(d, tmp_path / f"{NAME}.ssp", fmus)
    err = _refused(archive, "fmu", tmp_path, capsys)
    for n in needles:
        assert n in err


def test_same_unit_and_allowed_events_accepted(good: Path, tmp_path: Path) -> None:
    d = _copy(
        good,
        tmp_path,
        ("resources/plant.ssv", THETA0, THETA0.replace('value="0.0"', 'value="0.5" unit="rad"')),
    )
    ssd = d / SSD_NAME
    text = ssd.read_text()
    text = text.replace(
        '<ssd:Connector name="theta" kind="input">\n            <ssc:Real/>',
        '<ssd:Connector name="theta" kind="input">\n            <ssc:Real unit="rad"/>',
        1,
    )
    events = (
        _event("1.0", "set", "controller.theta_ref", "0.6"),
        _event("1.5", "override", "camera.frame", "3"),
        _event("1.6", "release", "camera.frame"),
    )
    ssd.write_text(text.replace(LAST_RECORD, LAST_RECORD + "".join(events), 1))
    loaded = load_scenario(d, backend="inprocess")
    assert loaded.scenario.component("plant").parameter("theta0") == 0.5
    assert [(e.action, e.value) for e in loaded.scenario.events] == [
        ("set", 0.6),
        ("override", 3.0),
        ("release", None),
    ]


def test_set_tunable_parameter_accepted(good: Path, fmus: Path, tmp_path: Path) -> None:
    d = _copy(good, tmp_path / "src", _after_records(_event("1.0", "set", "plant.alpha", "2")))
    archive = pack(d, tmp_path / f"{NAME}.ssp", fmus)
    member = "resources/CapsulePlant.fmu"
    with zipfile.ZipFile(archive) as zf:
        members = {i.filename: zf.read(i) for i in zf.infolist()}
    with zipfile.ZipFile(io.BytesIO(members[member])) as zf:
        inner = {i.filename: zf.read(i) for i in zf.infolist()}
    md = inner["modelDescription.xml"].decode()
    head, found, tail = md.partition('name="alpha"')
    assert found and 'variability="fixed"' in tail.split(">", 1)[0]
    inner["modelDescription.xml"] = (
        head + found + tail.replace('variability="fixed"', 'variability="tunable"', 1)
    ).encode()
    fmu = io.BytesIO()
    with zipfile.ZipFile(fmu, "w") as zf:
        for name, data in inner.items():
            zf.writestr(name, data)
    members[member] = fmu.getvalue()
    with zipfile.ZipFile(archive, "w") as zf:
        for name, data in members.items():
            zf.writestr(name, data)
    loaded = load_scenario(archive, backend="fmu")
    try:
        assert [(e.variable, e.value) for e in loaded.scenario.events] == [("plant.alpha", 2.0)]
    finally:
        loaded.cleanup()
