"""The bad-input cases' vocabulary: the good inputs, the edits that spoil one of them, and
the check that a command line refuses the result with one line naming the culprit.

Shared by ``test_bad_inputs.py`` (values, system structures, the command line) and
``test_bad_inputs_archives.py`` (archives, FMUs, table import); the good inputs are the
``bad_input_base`` fixture of ``tests/conftest.py``.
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
from capsule_cosim.harness.ssp import SSD_NAME, pack, write_sources

NAME = "mpc_cam30_0to30"
STOP = ["--stop-time", "0.01"]


@dataclass(frozen=True)
class Inputs:
    """The good inputs every case starts from."""

    sources: Path
    archive: Path
    tmp: Path
    monkeypatch: pytest.MonkeyPatch


def good_inputs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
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


def refusal_test(cases: list[Case]) -> Callable[..., None]:
    """The test that each of ``cases`` is refused: its exit status, one line on stderr
    naming the culprit, no traceback, and no results (the scenario cases stop before any
    FMU steps). Uses the ``bad_input_base`` fixture (``tests/conftest.py``)."""

    @pytest.mark.parametrize("case", cases, ids=[c.id for c in cases])
    def test(
        case: Case,
        bad_input_base: tuple[Path, Path],
        tmp_path: Path,
        monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str],
    ) -> None:
        inputs = Inputs(*bad_input_base, tmp_path, monkeypatch)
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

    return test
