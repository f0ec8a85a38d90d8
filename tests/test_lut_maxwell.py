"""Import of ANSYS Maxwell CSV exports: unit conversion, mapping, and every bad file."""

from __future__ import annotations

import csv
import math
import re
from pathlib import Path

import numpy as np
import pytest

from capsule_cosim.components.actuation import ActuationTable, TableError
from capsule_cosim.components.geometry import CapsuleGeometry
from capsule_cosim.components.magnetics.maxwell import (
    MaxwellFormatError,
    import_maxwell_table,
    parse_unit,
    read_maxwell_csv,
)
from capsule_cosim.harness.cli import main as cli

SUFFIX = " - Setup1 : LastAdaptive"
DEG = np.arange(0.0, 91.0, 5.0)

# SI values of the diagonal-pair export: magnet 1 and 2 forces (N) and torque (N m)
FX1 = 1e-3 * np.cos(np.radians(DEG))
FZ1 = 2e-3 * np.sin(np.radians(DEG)) + 1e-4
TY1 = 3e-4 * np.sin(np.radians(45 - DEG))
FX2 = -4e-3 * np.ones_like(DEG)
FZ2 = 5e-3 * np.cos(np.radians(2 * DEG))
TY2 = 6e-4 * np.sin(np.radians(45 - DEG))

HEADER = [
    "theta [deg]",
    "F_magnet1.Force_x [mNewton]" + SUFFIX,
    "F_magnet1.Force_y [uNewton]" + SUFFIX,
    "F_magnet1.Force_z [mNewton]" + SUFFIX,
    "Torque_magnet1.Torque [uNewtonMeter]" + SUFFIX,
    "F_magnet2.Force_x [newton]" + SUFFIX,
    "F_magnet2.Force_z [mNewton]" + SUFFIX,
    "Torque_magnet2.Torque [nNewtonMeter]" + SUFFIX,
]
MAP = (
    "F_magnet1.Force_x=coils13.magnet1.Fx,F_magnet1.Force_z=coils13.magnet1.Fz,"
    "Torque_magnet1.Torque=-coils13.magnet1.Ty,F_magnet2.Force_x=coils13.magnet2.Fx,"
    "F_magnet2.Force_z=coils13.magnet2.Fz,Torque_magnet2.Torque=-coils13.magnet2.Ty"
)


def _rows() -> list[list[str]]:
    rows = []
    for r, d in enumerate(DEG):
        rows.append(
            [
                f"{d:g}",
                repr(float(FX1[r] * 1e3)),
                "0.01",
                repr(float(FZ1[r] * 1e3)),
                repr(float(-TY1[r] * 1e6)),  # Maxwell torque about +Y = minus the pitch moment
                repr(float(FX2[r])),
                repr(float(FZ2[r] * 1e3)),
                repr(float(-TY2[r] * 1e9)),
            ]
        )
    return rows


def _write(path: Path, header: list[str], rows: list[list[str]]) -> Path:
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        w.writerows(rows)
    return path


@pytest.fixture
def good(tmp_path: Path) -> Path:
    return _write(tmp_path / "maxwell.csv", HEADER, _rows())


def test_the_library_import_checks_the_layout_and_the_pitch_range(
    good: Path, tmp_path: Path
) -> None:
    # What `capsule-cosim lut import` writes is what the library's import returns, with
    # the same refusals for a script that imports an export itself.
    t = import_maxwell_table(good, MAP)
    assert np.array_equal(t.tau, read_maxwell_csv(good, MAP).tau)
    semicolons = tmp_path / "semicolons.csv"
    semicolons.write_text(good.read_text().replace(",", ";"))
    with pytest.raises(TableError, match="separated by semicolons, not commas"):
        import_maxwell_table(semicolons, MAP)
    half = _write(tmp_path / "half.csv", HEADER, _rows()[: len(DEG) // 2 + 1])
    read_maxwell_csv(half, MAP)  # a readable export ...
    with pytest.raises(TableError, match="covers 0 to 45 deg, but the table must cover 0 to 90"):
        import_maxwell_table(half, MAP)  # ... that does not span the pitch range


def test_units() -> None:
    assert parse_unit("deg") == ("angle", pytest.approx(math.pi / 180))
    assert parse_unit("mm") == ("length", pytest.approx(1e-3))
    assert parse_unit("mNewton") == ("force", pytest.approx(1e-3))
    assert parse_unit("uNewton") == ("force", pytest.approx(1e-6))
    assert parse_unit("newton") == ("force", 1.0)
    assert parse_unit("NewtonMeter") == ("torque", 1.0)
    assert parse_unit("mNewtonMeter") == ("torque", pytest.approx(1e-3))
    assert parse_unit("uNewtonMeter") == ("torque", pytest.approx(1e-6))
    assert parse_unit("nNewtonMeter") == ("torque", pytest.approx(1e-9))
    assert parse_unit("mA") == ("current", pytest.approx(1e-3))
    with pytest.raises(KeyError):
        parse_unit("furlong")


def test_import_gives_the_same_numbers(good: Path) -> None:
    t = read_maxwell_csv(good, MAP)
    assert np.allclose(t.theta_rad, np.radians(DEG), rtol=1e-15)
    for k, share in ((0, 0.5), (2, 0.5), (1, 0.0), (3, 0.0)):
        assert np.allclose(t.force_x[:, k, 0], share * FX1, rtol=1e-12, atol=0)
        assert np.allclose(t.force_z[:, k, 0], share * FZ1, rtol=1e-12, atol=0)
        assert np.allclose(t.torque_y[:, k, 0], share * TY1, rtol=1e-12, atol=0)
        assert np.allclose(t.force_x[:, k, 1], share * FX2, rtol=1e-12, atol=0)
        assert np.allclose(t.force_z[:, k, 1], share * FZ2, rtol=1e-12, atol=0)
        assert np.allclose(t.torque_y[:, k, 1], share * TY2, rtol=1e-12, atol=0)
    # tau of the pair, from the table definition
    s1, s2 = CapsuleGeometry().magnet_axial_positions
    c, s = np.cos(t.theta_rad), np.sin(t.theta_rad)
    tau = TY1 + TY2 + s1 * (c * FZ1 - s * FX1) + s2 * (c * FZ2 - s * FX2)
    assert np.allclose(t.tau[:, 0] + t.tau[:, 2], tau, rtol=1e-12)
    assert "LastAdaptive" in t.provenance["solution"]


def test_current_scaling_and_cli_round_trip(good: Path, tmp_path: Path) -> None:
    half = read_maxwell_csv(good, MAP, current=0.5)
    one = read_maxwell_csv(good, MAP)
    assert np.allclose(half.tau, 2 * one.tau)
    out = tmp_path / "table.csv"
    assert cli.main(["lut", "import", str(good), "--out", str(out), "--map", MAP]) == 0
    back = ActuationTable.from_csv(out)
    assert np.allclose(back.tau, one.tau, rtol=1e-15)


def test_default_mapping_uses_table_names(tmp_path: Path) -> None:
    header = ["theta [rad]", "coil1_magnet1_Fx [mNewton]", "coil3_magnet2_Ty [mNewtonMeter]"]
    rows = [[f"{r:g}", "1", "2"] for r in (0.0, 0.5, 1.0, 1.5)]
    t = read_maxwell_csv(_write(tmp_path / "d.csv", header, rows))
    assert np.allclose(t.force_x[:, 0, 0], 1e-3)
    assert np.allclose(t.torque_y[:, 2, 1], 2e-3)


def _bad(tmp_path: Path, header: list[str], rows: list[list[str]]) -> Path:
    return _write(tmp_path / "bad.csv", header, rows)


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (
            lambda h, r: (h[:3] + h[4:], [x[:3] + x[4:] for x in r]),
            r"bad\.csv:1: missing column 'F_magnet1\.Force_z'",
        ),
        (
            lambda h, r: ([h[0], h[1].replace("mNewton", "mPound"), *h[2:]], r),
            r"bad\.csv:1: column 'F_magnet1\.Force_x': unknown unit \[mPound\]",
        ),
        (
            lambda h, r: (h, [r[0], r[2], r[1], *r[3:]]),
            r"bad\.csv:4: column 'theta': angles not sorted ascending \(5 after 10",
        ),
        (
            lambda h, r: (h, [r[0], r[1], [r[1][0], *r[2][1:]], *r[3:]]),
            r"bad\.csv:4: column 'theta': repeated angle 5",
        ),
        (
            lambda h, r: (h, [*r[:4], [r[4][0], "nan", *r[4][2:]], *r[5:]]),
            r"bad\.csv:6: column 'F_magnet1\.Force_x': NaN",
        ),
        (
            lambda h, r: (h, [*r[:6], [*r[6][:3], "1.2.3", *r[6][4:]], *r[7:]]),
            r"bad\.csv:8: column 'F_magnet1\.Force_z': non-numeric cell '1\.2\.3'",
        ),
        (
            lambda h, r: (["theta [mm]", *h[1:]], r),
            r"missing angle column",
        ),
        (
            lambda h, r: ([*h[:1], h[1].replace("mNewton", "mNewtonMeter"), *h[2:]], r),
            r"column 'F_magnet1\.Force_x': unit \[mNewtonMeter\] is a torque",
        ),
    ],
    ids=["missing", "unit", "unsorted", "repeated", "nan", "nonnumeric", "noangle", "dimension"],
)
def test_bad_files(tmp_path: Path, edit: object, message: str) -> None:
    header, rows = edit(list(HEADER), _rows())  # type: ignore[operator]
    path = _bad(tmp_path, header, rows)
    with pytest.raises(MaxwellFormatError, match=message) as info:
        read_maxwell_csv(path, MAP)
    assert isinstance(info.value, TableError) and isinstance(info.value, ValueError)
    assert str(path) in str(info.value)


def test_bad_mapping_and_cli_error(
    good: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(MaxwellFormatError, match="target must look like"):
        read_maxwell_csv(good, "F_magnet1.Force_x=coil9.magnet1.Fx")
    out = tmp_path / "t.csv"
    rc = cli.main(["lut", "import", str(good), "--out", str(out), "--map", "x=coil1.magnet1.Fq"])
    assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "capsule-cosim lut: error:" in err[0]
    rc = cli.main(["lut", "import", str(tmp_path / "none.csv"), "--out", str(out)])
    assert rc == 2


def _cli_error(args: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    """The one stderr line of a ``capsule-cosim lut`` refused with exit status 2."""
    assert cli.main(["lut", *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("capsule-cosim lut: error: "), err
    return err[0]


@pytest.mark.parametrize(
    ("data", "message"),
    [
        (b"\xff\xfe\x00\x01garbage\x00", "not UTF-8 text (it starts with the UTF-16 byte-order"),
        (b"theta [deg],a\n0,\xff\n", ":2: not UTF-8 text (byte 0xff at offset 16)"),
        (b"\xef\xbb\xbftheta [deg],a\n0,\xfe\n", ":2: not UTF-8 text (byte 0xfe at offset 19)"),
        (b"theta [deg],a\n0\x00,1\n", ":2: NUL character: not a text file"),
    ],
    ids=["utf16-bom", "bad-byte", "bad-byte-after-bom", "nul"],
)
def test_an_export_that_is_not_text_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], data: bytes, message: str
) -> None:
    path, out = tmp_path / "m.csv", tmp_path / "t.csv"
    path.write_bytes(data)
    with pytest.raises(MaxwellFormatError, match=re.escape(message)):
        read_maxwell_csv(path, MAP)
    args = ["import", str(path), "--map", "F_magnet1.Force_x=coils13.magnet1.Fx"]
    line = _cli_error([*args, "--out", str(out)], capsys)
    assert str(path) in line and message in line
    assert not out.exists()


@pytest.mark.parametrize(
    ("mapping", "message"),
    [
        ("", "the mapping is empty; give a mapping"),
        (" , ,", "the mapping is empty; give a mapping"),
        ("F_magnet1.Force_x=coil1.magnet1.Fx*0", "scale '0' must be a finite, non-zero number"),
        ("F_magnet1.Force_x=coil1.magnet1.Fx*1.2.3", "scale '1.2.3' must be a finite"),
        (
            "F_magnet1.Force_x=coil1.magnet1.Fx,F_magnet1.Force_x=coil2.magnet1.Fx",
            "column 'F_magnet1.Force_x' is mapped twice",
        ),
        ("zero=coil1.magnet1.Fx", "give zero force and torque at every angle"),
    ],
    ids=["empty", "separators", "zero-scale", "bad-scale", "twice", "zero-columns"],
)
def test_a_mapping_that_maps_nothing_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], mapping: str, message: str
) -> None:
    header = [*HEADER, "zero [mNewton]"]
    path = _write(tmp_path / "maxwell.csv", header, [[*r, "0"] for r in _rows()])
    out = tmp_path / "t.csv"
    with pytest.raises(MaxwellFormatError, match=re.escape(message)):
        read_maxwell_csv(path, mapping)
    line = _cli_error(["import", str(path), "--map", mapping, "--out", str(out)], capsys)
    assert str(path) in line and message in line
    assert not out.exists()


@pytest.mark.parametrize(
    ("header", "rows", "message"),
    [
        (
            # the same force for a second solution, after the last adaptive pass
            [*HEADER, HEADER[1].replace("LastAdaptive", "Adaptive_1")],
            [[*r, "999"] for r in _rows()],
            "column 'F_magnet1.Force_x' appears 2 times (header cells 2 (Setup1 : "
            "LastAdaptive), 9 (Setup1 : Adaptive_1))",
        ),
        (
            ["theta [rad]", *HEADER],
            [[repr(math.radians(float(r[0]))), *r] for r in _rows()],
            "column 'theta' appears 2 times (header cells 1, 2)",
        ),
    ],
    ids=["mapped", "angle"],
)
def test_a_column_name_the_header_repeats_is_refused(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    header: list[str],
    rows: list[list[str]],
    message: str,
) -> None:
    # Columns are mapped by name: which of two same-named columns was taken would be
    # a silent choice (the later one, here the earlier adaptive pass).
    path, out = _write(tmp_path / "maxwell.csv", header, rows), tmp_path / "t.csv"
    with pytest.raises(MaxwellFormatError, match=re.escape(f"{path}:1: {message}")):
        read_maxwell_csv(path, MAP)
    line = _cli_error(["import", str(path), "--map", MAP, "--out", str(out)], capsys)
    assert message in line
    assert not out.exists()


def test_degrees_under_a_rad_header_are_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # 0..90 read as radians spans 5157 deg: it covers 0 to 90 deg, and the spline
    # would run across two of its nodes over the capsule's whole range.
    path = _write(tmp_path / "maxwell.csv", ["theta [rad]", *HEADER[1:]], _rows())
    out = tmp_path / "t.csv"
    message = (
        "angle column 'theta [rad]' covers 0 to 5157 deg, more than a turn; the table must "
        "cover 0 to 90 deg; its values (0 to 90) look like degrees"
    )
    with pytest.raises(TableError, match=re.escape(message)):
        import_maxwell_table(path, MAP)
    line = _cli_error(["import", str(path), "--map", MAP, "--out", str(out)], capsys)
    assert str(path) in line and message in line
    assert not out.exists()
