"""Bad inputs a new user meets: each is refused with one line naming the culprit.

Every case runs the command line in process and asserts the exit status, that the one
line on stderr names the file, element and value at fault, and that no traceback is
printed. The scenario cases stop before any FMU steps: no results.csv is written.
"""

from __future__ import annotations

import io
import math
import os
import re
import shutil
import zipfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import pytest
from test_lut_maxwell import HEADER, MAP, _rows

from capsule_cosim.harness import workspace
from capsule_cosim.harness.cli.main import main
from capsule_cosim.harness.fmu.build import build_fmus
from capsule_cosim.harness.scenarios.catalogue import paper_scenario
from capsule_cosim.harness.ssp import SSD_NAME, archive, pack, reader, write_sources

NAME = "mpc_cam30_0to30"
STOP = ["--stop-time", "0.01"]


@dataclass(frozen=True)
class Inputs:
    """The good inputs every case starts from."""

    sources: Path
    archive: Path
    tmp: Path
    monkeypatch: pytest.MonkeyPatch


@pytest.fixture(scope="module")
def good(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """A scenario source folder and its archive with freshly built FMUs."""
    root = tmp_path_factory.mktemp("bad_inputs")
    sources = root / NAME
    write_sources(paper_scenario(NAME), sources)
    fmus = build_fmus(workspace.fmu_dir())
    ssp = pack(sources, root / f"{NAME}.ssp", next(iter(fmus.values())).parent)
    return sources, ssp


# --- helpers that make one bad input from a good one ------------------------------------


def _folder(i: Inputs) -> Path:
    d = i.tmp / "src" / NAME
    shutil.copytree(i.sources, d)
    return d


def _edit(path: Path, old: str, new: str) -> None:
    text = path.read_text()
    assert old in text, f"{path}: the edit must change the file"
    path.write_text(text.replace(old, new, 1))


def ssv(component: str, old: str, new: str) -> Callable[[Inputs], Path]:
    def make(i: Inputs) -> Path:
        d = _folder(i)
        _edit(d / "resources" / f"{component}.ssv", old, new)
        return d

    return make


def ssd(old: str, new: str) -> Callable[[Inputs], Path]:
    def make(i: Inputs) -> Path:
        d = _folder(i)
        _edit(d / SSD_NAME, old, new)
        return d

    return make


def _param(name: str, value: str, kind: str = "Real") -> str:
    return f'<ssv:Parameter name="{name}">\n      <ssv:{kind} value="{value}"/>'


def _rezip(data: bytes, edits: dict[str, bytes | None], extra: dict[str, bytes]) -> bytes:
    """A copy of the zip ``data`` with members replaced, removed (None) or added."""
    out = io.BytesIO()
    with zipfile.ZipFile(io.BytesIO(data)) as src, zipfile.ZipFile(out, "w") as dst:
        for info in src.infolist():
            if info.filename in edits:
                if edits[info.filename] is not None:
                    dst.writestr(info, edits[info.filename])  # type: ignore[arg-type]
            else:
                dst.writestr(info, src.read(info.filename))
        for name, payload in extra.items():
            dst.writestr(zipfile.ZipInfo(name), payload, compress_type=zipfile.ZIP_DEFLATED)
    return out.getvalue()


def ssp(
    member_edits: dict[str, bytes | None] | None = None,
    extra: dict[str, bytes] | None = None,
    fmu: str | None = None,
    fmu_edits: Callable[[bytes], bytes] | None = None,
) -> Callable[[Inputs], Path]:
    """A copy of the good archive; ``fmu_edits`` rewrites the FMU member ``fmu``."""

    def make(i: Inputs) -> Path:
        edits = dict(member_edits or {})
        if fmu is not None and fmu_edits is not None:
            with zipfile.ZipFile(i.archive) as zf:
                edits[fmu] = fmu_edits(zf.read(fmu))
        target = i.tmp / f"{NAME}.ssp"
        target.write_bytes(_rezip(i.archive.read_bytes(), edits, extra or {}))
        return target

    return make


def in_fmu(edits: dict[str, bytes | None], extra: dict[str, bytes] | None = None):
    return lambda data: _rezip(data, edits, extra or {})


def md_edit(old: bytes, new: bytes) -> Callable[[bytes], bytes]:
    def edit(data: bytes) -> bytes:
        with zipfile.ZipFile(io.BytesIO(data)) as zf:
            md = zf.read("modelDescription.xml")
        assert old in md
        return _rezip(data, {"modelDescription.xml": md.replace(old, new, 1)}, {})

    return edit


def archive_ssv(
    component: str,
    old: str,
    new: str,
    fmu: str | None = None,
    fmu_edits: Callable[[bytes], bytes] | None = None,
) -> Callable[[Inputs], Path]:
    """A copy of the good archive with one ``.ssv`` edited (and optionally one FMU)."""

    def make(i: Inputs) -> Path:
        member = f"resources/{component}.ssv"
        text = (i.sources / member).read_text()
        assert old in text
        return ssp({member: text.replace(old, new, 1).encode()}, fmu=fmu, fmu_edits=fmu_edits)(i)

    return make


def declare_max(variable: str, high: str) -> Callable[[bytes], bytes]:
    """Give ``variable`` the declared maximum ``high`` in an FMU's modelDescription.xml."""

    def edit(data: bytes) -> bytes:
        with zipfile.ZipFile(io.BytesIO(data)) as zf:
            md = zf.read("modelDescription.xml").decode()
        head, found, tail = md.partition(f'name="{variable}"')
        assert found
        real_start = tail.index("<Real")
        real_end = tail.index("/>", real_start)
        real = re.sub(r'\s(min|max)="[^"]*"', "", tail[real_start:real_end])
        tail = tail[:real_start] + real + f' max="{high}"' + tail[real_end:]
        return _rezip(data, {"modelDescription.xml": (head + found + tail).encode()}, {})

    return edit


def not_a_zip(i: Inputs) -> Path:
    target = i.tmp / f"{NAME}.ssp"
    target.write_bytes(b"PK this is not a zip archive")
    return target


def zeros(n: int) -> bytes:
    return b"\0" * n


def maxwell(tmp: Path, deg: list[float] | None = None, sep: str = ",", bom: bool = False) -> Path:
    """A Maxwell export (the diagonal-pair export of the lut tests), edited."""
    rows = _rows()
    if deg is not None:
        rows = [[f"{d:g}", *r[1:]] for d, r in zip(deg, rows, strict=False)]
    text = "\n".join(
        sep.join(f'"{c}"' if sep == "," and " " in c else c for c in r) for r in [HEADER, *rows]
    )
    path = tmp / "maxwell.csv"
    path.write_bytes(("\ufeff" if bom else "").encode() + text.encode())
    return path


# --- the cases --------------------------------------------------------------------------


@dataclass(frozen=True)
class Case:
    """One bad input: how to make it, the command line, the exit status, the culprit."""

    id: str
    make: Callable[[Inputs], Path]
    args: Callable[[Path, Inputs], list[str]]
    code: int
    needles: tuple[str, ...]


def run_args(backend: str = "inprocess", *extra: str) -> Callable[[Path, Inputs], list[str]]:
    return lambda p, i: [
        "run",
        str(p),
        "--backend",
        backend,
        "--out",
        str(i.tmp / "out"),
        *STOP,
        *extra,
    ]


def run_fmu(*extra: str) -> Callable[[Path, Inputs], list[str]]:
    return run_args("fmu", *extra)


def lut(*extra: str) -> Callable[[Path, Inputs], list[str]]:
    return lambda p, i: [
        "lut",
        "import",
        str(p),
        "--map",
        MAP,
        "--out",
        str(i.tmp / "t.csv"),
        *extra,
    ]


def good_folder(i: Inputs) -> Path:
    return i.sources


def limit(module: object, name: str, value: int) -> Callable[[Inputs], Path]:
    def make(i: Inputs) -> Path:
        i.monkeypatch.setattr(module, name, value)
        return i.archive

    return make


def a_file(i: Inputs) -> Path:
    f = i.tmp / "taken"
    f.write_text("not a folder")
    return f


def lut_file(deg: list[float] | None = None, sep: str = ",", bom: bool = False):
    return lambda i: maxwell(i.tmp, deg, sep, bom)


DEG10_50 = [10 + 40 * k / 18 for k in range(19)]
RAD = [math.radians(5 * k) for k in range(19)]
SSD_FILE = f"{NAME}/{SSD_NAME}"
FMU_MEMBER = "resources/CapsulePlant.fmu"
BINARY = "binaries/linux64/CapsulePlant.so"

CASES = [
    # .ssv values
    Case(
        "ssv-duplicate-parameter",
        ssv(
            "driver",
            _param("tau_c", "0.03"),
            _param("tau_c", "0.03") + "\n    </ssv:Parameter>\n    " + _param("tau_c", "0.5"),
        ),
        run_args(),
        2,
        ("driver.ssv", "parameter tau_c", "given twice", "'0.03'", "'0.5'"),
    ),
    Case(
        "ssv-below-exclusive-minimum",
        ssv("driver", _param("tau_c", "0.03"), _param("tau_c", "0.0")),
        run_args(),
        2,
        ("driver.ssv", "component driver", "parameter tau_c", "value 0.0", "minimum"),
    ),
    Case(
        "ssv-negative",
        ssv("driver", _param("coil_r", "6.1"), _param("coil_r", "-6.1")),
        run_args(),
        2,
        ("driver.ssv", "parameter coil_r", "value -6.1"),
    ),
    Case(
        "ssv-above-maximum",
        ssv("plant", _param("theta0", "0.0"), _param("theta0", "2.0")),
        run_args(),
        2,
        ("plant.ssv", "parameter theta0", "value 2.0", "maximum"),
    ),
    Case(
        "ssv-integer-below-minimum",
        ssv("imu", _param("seed", "1", "Integer"), _param("seed", "-1", "Integer")),
        run_args(),
        2,
        ("imu.ssv", "parameter seed", "value -1"),
    ),
    Case(
        "ssv-zero-rate",
        ssv("imu", _param("rate_hz", "50.0"), _param("rate_hz", "0")),
        run_args(),
        2,
        ("imu.ssv", "parameter rate_hz", "value 0"),
    ),
    Case(
        "ssv-restitution-over-one",
        ssv("plant", _param("restitution", "0.2"), _param("restitution", "1.5")),
        run_args(),
        2,
        ("plant.ssv", "parameter restitution", "value 1.5"),
    ),
    Case(
        "ssv-nan",
        ssv("plant", _param("alpha", "1.0"), _param("alpha", "NaN")),
        run_args(),
        2,
        ("plant.ssv", "parameter alpha", "not finite"),
    ),
    Case(
        "ssv-not-a-number",
        ssv("plant", _param("alpha", "1.0"), _param("alpha", "one")),
        run_args(),
        2,
        ("plant.ssv", "SSP 1.0 schema", "'one'"),
    ),
    Case(
        "ssv-output-given-a-value",
        ssv("plant", _param("alpha", "1.0"), _param("theta", "1.0")),
        run_args(),
        2,
        ("plant.ssv", "parameter theta", "output"),
    ),
    Case(
        "ssv-integer-for-real-type",
        ssv("imu", _param("seed", "1", "Integer"), _param("seed", "1.5")),
        run_args(),
        2,
        ("imu.ssv", "parameter seed", "type mismatch"),
    ),
    Case(
        "ssv-cross-check-at-set-up",
        ssv("plant", _param("theta_min", "0.0"), _param("theta_min", "2.0")),
        run_args(),
        2,
        ("component plant", "set-up", "theta_min must be below theta_max"),
    ),
    Case(
        "ssv-bound-twice",
        ssd(
            '<ssd:ParameterBinding source="resources/driver.ssv"/>',
            '<ssd:ParameterBinding source="resources/driver.ssv"/>\n          <ssd:ParameterBinding source="resources/driver.ssv"/>',
        ),
        run_args(),
        2,
        ("driver.ssv", "parameter tau_c", "given again"),
    ),
    # the system structure
    Case(
        "ssd-nested-ssp-definition",
        ssd(
            'name="imu" type="application/x-fmu-sharedlibrary"',
            'name="imu" type="application/x-ssp-definition"',
        ),
        run_args(),
        2,
        (SSD_FILE, "component imu", "application/x-ssp-definition", "not supported"),
    ),
    Case(
        "ssd-ssp-package",
        ssd(
            'name="camera" type="application/x-fmu-sharedlibrary"',
            'name="camera" type="application/x-ssp-package"',
        ),
        run_args(),
        2,
        (SSD_FILE, "component camera", "application/x-ssp-package"),
    ),
    Case(
        "ssd-duplicate-component",
        ssd('<ssd:Component name="camera"', '<ssd:Component name="imu"'),
        run_args(),
        2,
        (SSD_FILE, "component imu", "duplicate component name"),
    ),
    Case(
        "ssd-unknown-record",
        ssd('<cc:Record variable="plant.omega"/>', '<cc:Record variable="plant.omegax"/>'),
        run_args(),
        2,
        (SSD_FILE, "plant.omegax", "no variable"),
    ),
    Case(
        "ssd-record-step-zero",
        ssd('recordStep="0.001"', 'recordStep="0"'),
        run_args(),
        2,
        (SSD_FILE, "recordStep", "not positive"),
    ),
    Case(
        "ssd-unknown-source-component",
        ssd(
            'startElement="imu" startConnector="gyro"', 'startElement="imux" startConnector="gyro"'
        ),
        run_args(),
        2,
        (SSD_FILE, "no component 'imux'"),
    ),
    Case(
        "ssd-missing-ssv",
        ssd('source="resources/camera.ssv"', 'source="resources/kamera.ssv"'),
        run_args(),
        2,
        (SSD_FILE, "component camera", "kamera.ssv", "missing"),
    ),
    Case(
        "ssd-ssv-leaves-archive",
        ssd('source="resources/camera.ssv"', 'source="../camera.ssv"'),
        run_args(),
        2,
        (SSD_FILE, "component camera", "../camera.ssv"),
    ),
    # the command line
    Case(
        "stop-time-not-after-start",
        good_folder,
        run_args("inprocess", "--stop-time", "0"),
        2,
        ("stop time 0",),
    ),
    Case(
        "stop-time-garbage",
        good_folder,
        run_args("inprocess", "--stop-time", "soon"),
        2,
        ("--stop-time soon",),
    ),
    Case(
        "stop-time-absurd",
        good_folder,
        run_args("inprocess", "--stop-time", "1e9"),
        2,
        ("stop time 1e+09 s", "h of wall time", "--yes"),
    ),
    Case(
        "step-timeout-zero",
        good_folder,
        run_args("inprocess", "--step-timeout", "0"),
        2,
        ("--step-timeout 0",),
    ),
    Case(
        "step-timeout-nan",
        good_folder,
        run_args("inprocess", "--step-timeout", "nan"),
        2,
        ("--step-timeout nan",),
    ),
    Case(
        "isolate-in-process",
        good_folder,
        run_args("inprocess", "--isolate"),
        2,
        ("--isolate", "--backend fmu"),
    ),
    Case(
        "out-is-a-file",
        a_file,
        lambda p, i: ["run", str(i.sources), "--backend", "inprocess", "--out", str(p), *STOP],
        2,
        ("--out", str(Path("taken")), "is a file"),
    ),
    Case(
        "out-under-a-file",
        a_file,
        lambda p, i: [
            "run",
            str(i.sources),
            "--backend",
            "inprocess",
            "--out",
            str(p / "sub"),
            *STOP,
        ],
        2,
        ("--out", "taken/sub", "cannot write"),
    ),
    Case(
        "out-unwritable",
        good_folder,
        lambda p, i: [
            "run",
            str(p),
            "--backend",
            "inprocess",
            "--out",
            "/proc/capsule-cosim-out",
            *STOP,
        ],
        2,
        ("--out /proc/capsule-cosim-out", "cannot write"),
    ),
    Case("no-such-scenario-path", lambda i: i.tmp / "nowhere.ssp", run_args(), 2, ("nowhere.ssp",)),
    # archives and FMUs
    Case("archive-not-a-zip", not_a_zip, run_fmu(), 2, (f"{NAME}.ssp", "not a readable")),
    Case(
        "archive-zip-bomb",
        ssp(extra={"resources/bomb.bin": zeros(64 * 2**20)}),
        run_fmu(),
        2,
        (f"{NAME}.ssp", "resources/bomb.bin", "zip bomb"),
    ),
    Case(
        "archive-member-over-limit",
        limit(archive, "MAX_MEMBER_BYTES", 100_000),
        run_fmu(),
        2,
        (f"{NAME}.ssp", "member 'resources/", "over the limit"),
    ),
    Case(
        "archive-total-over-limit",
        limit(archive, "MAX_TOTAL_BYTES", 1_000_000),
        run_fmu(),
        2,
        (f"{NAME}.ssp", "add up", "over the limit"),
    ),
    Case(
        "archive-ssd-over-limit",
        limit(reader, "MAX_XML_BYTES", 1000),
        run_fmu(),
        2,
        (SSD_NAME, "larger than the 1000 bytes"),
    ),
    Case(
        "archive-zip-slip",
        ssp(extra={"../evil.txt": b"x"}),
        run_fmu(),
        2,
        ("'../evil.txt'", "zip-slip"),
    ),
    Case(
        "archive-fmu-missing",
        ssp(member_edits={FMU_MEMBER: None}),
        run_fmu(),
        2,
        ("component plant", FMU_MEMBER, "missing"),
    ),
    Case(
        "fmu-not-a-zip",
        ssp(fmu=FMU_MEMBER, fmu_edits=lambda d: b"garbage"),
        run_fmu(),
        2,
        ("component plant", FMU_MEMBER, "unreadable"),
    ),
    Case(
        "fmu-no-binary-for-platform",
        ssp(fmu=FMU_MEMBER, fmu_edits=in_fmu({BINARY: None})),
        run_fmu(),
        2,
        ("component plant", FMU_MEMBER, "no binary for this platform", BINARY, "win64"),
    ),
    Case(
        "fmu-garbage-binary",
        ssp(fmu=FMU_MEMBER, fmu_edits=in_fmu({BINARY: b"this is no shared library"})),
        run_fmu(),
        2,
        ("component plant", FMU_MEMBER, BINARY, "not a shared library"),
    ),
    Case(
        "fmu-truncated-binary",
        ssp(fmu=FMU_MEMBER, fmu_edits=in_fmu({BINARY: b"\x7fELF" + zeros(60)})),
        run_fmu(),
        2,
        (f"{NAME}.ssp", "component plant", "set-up", "CapsulePlant.fmu cannot be loaded"),
    ),
    Case(
        "fmu-zip-bomb",
        ssp(fmu=FMU_MEMBER, fmu_edits=in_fmu({}, {"resources/bomb.bin": zeros(64 * 2**20)})),
        run_fmu(),
        2,
        ("component plant", FMU_MEMBER, "resources/bomb.bin", "zip bomb"),
    ),
    Case(
        "fmu-no-cosimulation",
        ssp(fmu=FMU_MEMBER, fmu_edits=md_edit(b"<CoSimulation", b"<ModelExchange")),
        run_fmu(),
        2,
        ("component plant", FMU_MEMBER),
    ),
    Case(
        "fmu-ssv-above-declared-max",
        archive_ssv(
            "plant",
            _param("theta0", "0.0"),
            _param("theta0", "1.0"),
            fmu=FMU_MEMBER,
            fmu_edits=declare_max("theta0", "0.5"),
        ),
        run_fmu(),
        2,
        (
            "plant.ssv",
            "parameter theta0",
            "value 1.0",
            "maximum <= 0.5",
            "modelDescription.xml",
            FMU_MEMBER,
        ),
    ),
    # lut import
    Case(
        "lut-partial-range",
        lut_file(DEG10_50),
        lut(),
        2,
        ("maxwell.csv", "theta [deg]", "covers 10 to 50 deg", "0 to 90 deg"),
    ),
    Case(
        "lut-radians-under-deg",
        lut_file(RAD),
        lut(),
        2,
        ("maxwell.csv", "theta [deg]", "look like radians", "1.571"),
    ),
    Case(
        "lut-semicolons-with-bom",
        lut_file(sep=";", bom=True),
        lut(),
        2,
        ("maxwell.csv:1", "semicolons"),
    ),
    Case("lut-tabs", lut_file(sep="\t"), lut(), 2, ("maxwell.csv:1", "tabs")),
    Case("lut-missing-file", lambda i: i.tmp / "none.csv", lut(), 2, ("none.csv", "cannot read")),
    Case(
        "lut-unwritable-out",
        lut_file(),
        lambda p, i: ["lut", "import", str(p), "--map", MAP, "--out", "/proc/capsule-table.csv"],
        2,
        ("/proc/capsule-table.csv", "cannot write"),
    ),
]


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_bad_input_is_one_line_naming_the_culprit(
    case: Case,
    good: tuple[Path, Path],
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    inputs = Inputs(good[0], good[1], tmp_path, monkeypatch)
    path = case.make(inputs)
    cwd = os.getcwd()
    rc = main(case.args(path, inputs))
    assert os.getcwd() == cwd  # a binary that fails to load leaves the process where it was
    err = capsys.readouterr().err
    assert rc == case.code, err
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    for needle in case.needles:
        assert needle in lines[0], f"{needle!r} not in {lines[0]!r}"
    assert not (tmp_path / "out" / "results.csv").exists()  # stopped before simulating


def test_there_are_at_least_forty_cases() -> None:
    assert len(CASES) >= 40
    assert len({c.id for c in CASES}) == len(CASES)


def test_a_value_an_fmu_refuses_at_initialisation_is_named_with_its_reason(
    good: tuple[Path, Path],
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    """A cross-check of two parameters, which no declared range expresses, is the FMU's
    to make: the run stops at its first step with the FMU's own reason."""
    inputs = Inputs(good[0], good[1], tmp_path, monkeypatch)
    path = archive_ssv("plant", _param("theta_min", "0.0"), _param("theta_min", "2.0"))(inputs)
    rc = main(run_fmu()(path, inputs))
    err = capsys.readouterr().err
    assert rc == 1 and "Traceback" not in err, err
    (line,) = err.strip().splitlines()
    assert "component plant failed at t = 0.000000 s" in line
    assert (
        "CapsulePlant initialization: ValueError: PlantParams: theta_min must be below theta_max"
        in line
    )
