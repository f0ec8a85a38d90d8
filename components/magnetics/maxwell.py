"""Import of ANSYS Maxwell CSV exports (parametric sweeps over the pitch angle).

Maxwell writes one column per swept variable, then one per output expression, each
header ``Name [unit]`` with an automatic unit prefix (``"theta [deg]"``,
``"F_magnet1.Force_x [mNewton]"``, ``"Torque1.Torque [uNewtonMeter]"``), optionally with
a solution suffix (``"... [mNewton] - Setup1 : LastAdaptive"``). Force parameters give
``_mag, _x, _y, _z`` columns; a torque parameter is one scalar about its axis.

Mapping
-------
A mapping names, for each table quantity, the column that holds it: keys are column
names (without unit and suffix), values are targets ``coilK.magnetJ.Q`` with
``Q`` one of ``Fx``, ``Fz``, ``Ty``, optionally with a leading ``-`` to flip the sign
(a Maxwell torque about +Y is minus the pitch moment of :mod:`components.actuation`,
because theta turns from +X towards +Z), and optionally a scale ``*FACTOR``. A target
``coilsKL.magnetJ.Q`` (e.g. ``coils13``) splits the column equally among those coils:
valid when they are always driven together with equal currents (the paper's diagonal
pair). As text (the CLI's ``--map``): ``COL=TARGET,COL=TARGET,...``. A column name that
the header repeats (two solutions exported under one name) cannot be mapped and is
refused. Without a mapping,
columns named like the table's own (``coil1_magnet1_Fx``) are taken. Unmapped
quantities are zero (a coil the export does not describe contributes nothing); they
are listed in the provenance; a mapping that gives no load at all (no entry, or only
columns of zeros) is refused. ``tau`` is computed from ``Fx, Fz, Ty`` and the magnet
positions of the capsule geometry, as the table defines it.

The values are divided by ``current`` (A, the excitation current of the export) to
give per-ampere values; the angle is the first column with an angle unit unless named.

The export is read as UTF-8 text (ASCII included), with or without a byte-order mark,
as Maxwell writes it; other bytes (a UTF-16 file re-saved by an editor, a binary file)
are refused.

Errors are :class:`MaxwellFormatError` (a :class:`components.actuation.TableError`,
hence a ``ValueError``); the message names the file, the line and the column.
"""

from __future__ import annotations

import codecs
import csv
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..actuation import (
    N_COILS,
    N_MAGNETS,
    ActuationTable,
    TableError,
    check_import_layout,
    check_pitch_coverage,
)
from ..geometry import CapsuleGeometry


class MaxwellFormatError(TableError):
    """A Maxwell export that cannot be imported (file, line and column named)."""


#: Base units (matched case-insensitively) -> (dimension, factor to SI).
_BASES: dict[str, tuple[str, float]] = {
    "deg": ("angle", math.pi / 180),
    "degree": ("angle", math.pi / 180),
    "rad": ("angle", 1.0),
    "m": ("length", 1.0),
    "meter": ("length", 1.0),
    "newton": ("force", 1.0),
    "n": ("force", 1.0),
    "newtonmeter": ("torque", 1.0),
    "a": ("current", 1.0),
    "amp": ("current", 1.0),
}
#: SI prefixes (case-sensitive, as Maxwell writes them).
_PREFIXES: dict[str, float] = {
    "G": 1e9,
    "M": 1e6,
    "k": 1e3,
    "c": 1e-2,
    "m": 1e-3,
    "u": 1e-6,
    "n": 1e-9,
    "p": 1e-12,
}
_HEADER = re.compile(r"^\s*(?P<name>.*?)\s*\[(?P<unit>[^\]]*)\]\s*(?:-\s*(?P<suffix>.*?))?\s*$")
_TARGET = re.compile(
    r"^\s*(?P<sign>-?)\s*coils?(?P<coils>[1-4]+)\.magnet(?P<magnet>[12])\.(?P<q>Fx|Fz|Ty)"
    r"\s*(?:\*\s*(?P<scale>[-+0-9.eE]+))?\s*$"
)


def parse_unit(unit: str) -> tuple[str, float]:
    """Dimension and SI factor of a Maxwell unit string.

    Parameters
    ----------
    unit : str
        E.g. ``"deg"``, ``"mm"``, ``"mNewton"``, ``"uNewtonMeter"``, ``"mA"``.

    Returns
    -------
    (dimension, factor) : tuple[str, float]
        Dimension is ``angle``, ``length``, ``force``, ``torque`` or ``current``;
        ``value_SI = value * factor``.

    Raises
    ------
    KeyError
        Unknown unit.
    """
    u = unit.strip()
    if u.lower() in _BASES:
        return _BASES[u.lower()]
    if len(u) > 1 and u[0] in _PREFIXES and u[1:].lower() in _BASES:
        dim, f = _BASES[u[1:].lower()]
        if dim != "angle":
            return dim, f * _PREFIXES[u[0]]
    raise KeyError(unit)


@dataclass(frozen=True)
class Column:
    """One parsed header cell: name, unit, dimension, SI factor, solution suffix."""

    index: int
    name: str
    unit: str
    dimension: str
    factor: float
    suffix: str


@dataclass(frozen=True)
class Target:
    """Where a column goes: coils (0-based), magnet (0-based), quantity, scale."""

    coils: tuple[int, ...]
    magnet: int
    quantity: str
    scale: float


def parse_mapping(spec: str | Mapping[str, str]) -> dict[str, Target]:
    """Parse a mapping ``COL=TARGET,...`` (or a dict) into targets.

    Parameters
    ----------
    spec : str or mapping
        ``COL=TARGET,...`` or ``{COL: TARGET}`` (see the module docstring).

    Returns
    -------
    dict
        Column name -> :class:`Target`, in the order given.

    Raises
    ------
    ValueError
        Malformed entry, a column mapped twice, a scale that is zero or not finite (the
        entry is named), or no entry at all.
    """
    items = (
        list(spec.items())
        if isinstance(spec, Mapping)
        else [tuple(e.split("=", 1)) for e in _split_spec(spec)]
    )
    if not items:
        # An empty mapping would import every quantity as zero: a table that
        # actuates nothing, written without complaint.
        raise ValueError("the mapping is empty; give a mapping (--map COLUMN=coil1.magnet1.Fx,...)")
    out: dict[str, Target] = {}
    for item in items:
        if len(item) != 2 or not str(item[0]).strip():
            raise ValueError(f"mapping entry {'='.join(map(str, item))!r} is not COLUMN=TARGET")
        col, target = str(item[0]).strip(), item[1]
        m = _TARGET.match(target) if isinstance(target, str) else None
        if m is None:
            raise ValueError(
                f"mapping entry {col}={target}: target must look like coil1.magnet2.Fx, "
                "-coil1.magnet1.Ty, coils13.magnet1.Fz or coil2.magnet1.Fx*0.5"
            )
        if col in out:
            raise ValueError(f"mapping entry {col}={target}: column {col!r} is mapped twice")
        coils = tuple(sorted({int(c) - 1 for c in m["coils"]}))
        scale = 1.0
        if m["scale"]:
            try:
                scale = float(m["scale"])
            except ValueError:
                scale = math.nan
            if not math.isfinite(scale) or scale == 0:
                raise ValueError(
                    f"mapping entry {col}={target}: scale {m['scale']!r} must be a finite, "
                    "non-zero number"
                )
        if m["sign"]:
            scale = -scale
        out[col] = Target(coils, int(m["magnet"]) - 1, m["q"], scale / len(coils))
    return out


def _split_spec(spec: str) -> list[str]:
    return [e for e in (p.strip() for p in spec.split(",")) if e]


def default_mapping() -> dict[str, Target]:
    """Columns named like the table's own quantities: ``coilK_magnetJ_Q``."""
    return {
        f"coil{k + 1}_magnet{j + 1}_{q}": Target((k,), j, q, 1.0)
        for k in range(N_COILS)
        for j in range(N_MAGNETS)
        for q in ("Fx", "Fz", "Ty")
    }


def read_export_text(path: str | Path) -> str:
    """The text of a Maxwell export: UTF-8 (ASCII included), a byte-order mark dropped.

    Parameters
    ----------
    path : str or Path
        The export.

    Returns
    -------
    str
        Its text.

    Raises
    ------
    MaxwellFormatError
        The file cannot be read, starts with a UTF-16 or UTF-32 byte-order mark, is not
        UTF-8 (the first bad byte, its line and its offset named) or holds a NUL
        character (binary data).
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise MaxwellFormatError(f"{path}: cannot read ({exc.strerror})") from exc
    # UTF-32-LE's mark begins with UTF-16-LE's, so the longer marks are tested first.
    for bom, name in (
        (codecs.BOM_UTF32_LE, "UTF-32"),
        (codecs.BOM_UTF32_BE, "UTF-32"),
        (codecs.BOM_UTF16_LE, "UTF-16"),
        (codecs.BOM_UTF16_BE, "UTF-16"),
    ):
        if data.startswith(bom):
            raise MaxwellFormatError(
                f"{path}: not UTF-8 text (it starts with the {name} byte-order mark "
                f"{bom.hex(' ').upper()}); save the export as UTF-8 or ASCII "
                "comma-separated values"
            )
    skip = len(codecs.BOM_UTF8) if data.startswith(codecs.BOM_UTF8) else 0
    try:
        text = data[skip:].decode("utf-8")
    except UnicodeDecodeError as exc:
        offset = skip + exc.start
        line = data.count(b"\n", 0, offset) + 1
        raise MaxwellFormatError(
            f"{path}:{line}: not UTF-8 text (byte 0x{data[offset]:02x} at offset {offset}); "
            "save the export as UTF-8 or ASCII comma-separated values"
        ) from None
    nul = text.find("\x00")
    if nul >= 0:
        # csv reads a NUL as part of a cell, so binary data would otherwise surface
        # as a puzzling missing column.
        line = text.count("\n", 0, nul) + 1
        raise MaxwellFormatError(f"{path}:{line}: NUL character: not a text file")
    return text


def import_maxwell_table(
    path: str | Path,
    mapping: str | Mapping[str, str] | None = None,
    angle_column: str | None = None,
    current: float = 1.0,
    capsule: CapsuleGeometry | None = None,
) -> ActuationTable:
    """A Maxwell export as a table the plant can load: :func:`read_maxwell_csv` between
    the checks of the file and of the pitch range.

    The encoding is checked first (:func:`read_export_text`): the layout check
    (:func:`components.actuation.check_import_layout`) reads the header with
    undecodable bytes replaced, and would name a separator inside a UTF-16 file. The
    table must then span the capsule's pitch range
    (:func:`components.actuation.check_pitch_coverage`). Parameters as
    :func:`read_maxwell_csv`.

    Raises
    ------
    TableError
        A :class:`MaxwellFormatError`, a header not separated by commas, or a table
        that does not cover 0 to 90 deg; the message names the file.
    """
    read_export_text(path)
    check_import_layout(path)
    table = read_maxwell_csv(path, mapping, angle_column, current, capsule)
    check_pitch_coverage(table, str(path))
    return table


def read_maxwell_csv(
    path: str | Path,
    mapping: str | Mapping[str, str] | None = None,
    angle_column: str | None = None,
    current: float = 1.0,
    capsule: CapsuleGeometry | None = None,
) -> ActuationTable:
    """Read a Maxwell CSV export into an :class:`ActuationTable` (per ampere, SI).

    Parameters
    ----------
    path : str or Path
        The export.
    mapping : str or mapping, optional
        Column name -> target (see the module docstring); default: columns named like the
        table's quantities.
    angle_column : str, optional
        Name of the pitch angle column (default: the first column with an angle unit).
    current : float
        Excitation current of the export, A (values are divided by it).
    capsule : CapsuleGeometry, optional
        Magnet positions for ``tau`` (default: the paper's).

    Returns
    -------
    ActuationTable

    Raises
    ------
    MaxwellFormatError
        A file that is not UTF-8 text, missing column, a needed column name that the
        header repeats, unknown unit, unsorted or repeated angles, NaN, non-numeric
        cell, bad or empty mapping, a table that is
        zero at every angle; the message names the file, line and column.
    """
    path = Path(path)
    capsule = capsule or CapsuleGeometry()
    if not (math.isfinite(current) and current != 0):
        raise MaxwellFormatError(f"{path}: excitation current must be finite and non-zero")
    text = read_export_text(path)
    rows = [(n, r) for n, r in enumerate(csv.reader(text.splitlines()), start=1) if r]
    if not rows:
        raise MaxwellFormatError(f"{path}: empty file, no header row")
    header_line, header = rows[0]
    columns: dict[str, Column] = {}
    repeated: dict[str, list[Column]] = {}
    for i, cell in enumerate(header):
        m = _HEADER.match(cell)
        if m is None:
            column = Column(i, cell.strip(), "", "", 1.0, "")
        else:
            name, unit = m["name"], m["unit"]
            try:
                dim, factor = parse_unit(unit)
            except KeyError:
                dim, factor = "unknown", math.nan
            column = Column(i, name, unit, dim, factor, m["suffix"] or "")
        if column.name in columns:
            repeated.setdefault(column.name, [columns[column.name]]).append(column)
        columns[column.name] = column
    try:
        targets = default_mapping() if mapping is None else parse_mapping(mapping)
    except ValueError as exc:
        raise MaxwellFormatError(f"{path}: {exc}") from None
    if mapping is None:
        targets = {c: t for c, t in targets.items() if c in columns}
        if not targets:
            raise MaxwellFormatError(
                f"{path}:{header_line}: no column named like coil1_magnet1_Fx; "
                "give a mapping (--map COLUMN=coil1.magnet1.Fx,...)"
            )
    # angle column
    if angle_column is None:
        angle = next((c for c in columns.values() if c.dimension == "angle"), None)
        if angle is None:
            raise MaxwellFormatError(
                f"{path}:{header_line}: missing angle column (no header with unit deg or rad)"
            )
    elif angle_column not in columns:
        raise MaxwellFormatError(f"{path}:{header_line}: missing angle column {angle_column!r}")
    else:
        angle = columns[angle_column]
    needed = [angle] + [_need(path, header_line, columns, c) for c in targets]
    for col in needed:
        if col.name in repeated:
            # Columns are mapped by name: of two solutions (or setups) exported under
            # one name, either could be taken without a word.
            cells = repeated[col.name]
            where = ", ".join(
                f"{c.index + 1}" + (f" ({c.suffix})" if c.suffix else "") for c in cells
            )
            raise MaxwellFormatError(
                f"{path}:{header_line}: column {col.name!r} appears {len(cells)} times "
                f"(header cells {where}); rename one, or export one solution per column name"
            )
    expected = {"Fx": "force", "Fz": "force", "Ty": "torque"}
    for col in needed:
        if col.dimension == "unknown":
            raise MaxwellFormatError(
                f"{path}:{header_line}: column {col.name!r}: unknown unit [{col.unit}]"
            )
        if not col.unit:
            raise MaxwellFormatError(
                f"{path}:{header_line}: column {col.name!r}: header has no [unit]"
            )
    if angle.dimension != "angle":
        raise MaxwellFormatError(
            f"{path}:{header_line}: column {angle.name!r}: unit [{angle.unit}] is not an angle"
        )
    for name, tgt in targets.items():
        col = columns[name]
        if col.dimension != expected[tgt.quantity]:
            raise MaxwellFormatError(
                f"{path}:{header_line}: column {name!r}: unit [{col.unit}] is a "
                f"{col.dimension}, but {tgt.quantity} needs a {expected[tgt.quantity]}"
            )
    data_rows = rows[1:]
    if len(data_rows) < 4:
        raise MaxwellFormatError(f"{path}: needs at least 4 angle rows, found {len(data_rows)}")
    n = len(data_rows)
    values = np.empty((n, len(needed)))
    for r, (line, row) in enumerate(data_rows):
        for c, col in enumerate(needed):
            if col.index >= len(row):
                raise MaxwellFormatError(f"{path}:{line}: column {col.name!r}: cell missing")
            cell = row[col.index].strip()
            try:
                v = float(cell)
            except ValueError:
                raise MaxwellFormatError(
                    f"{path}:{line}: column {col.name!r}: non-numeric cell {cell!r}"
                ) from None
            if not math.isfinite(v):
                raise MaxwellFormatError(
                    f"{path}:{line}: column {col.name!r}: NaN or infinite value {cell!r}"
                )
            values[r, c] = v * col.factor
    theta = values[:, 0]
    for r in range(1, n):
        line, row = data_rows[r]
        here = row[angle.index].strip()
        before = data_rows[r - 1][1][angle.index].strip()
        if theta[r] == theta[r - 1]:
            raise MaxwellFormatError(
                f"{path}:{line}: column {angle.name!r}: repeated angle {here} [{angle.unit}]"
            )
        if theta[r] < theta[r - 1]:
            raise MaxwellFormatError(
                f"{path}:{line}: column {angle.name!r}: angles not sorted ascending "
                f"({here} after {before} [{angle.unit}])"
            )
    arrays = {q: np.zeros((n, N_COILS, N_MAGNETS)) for q in ("Fx", "Fz", "Ty")}
    filled = set()
    for c, tgt in enumerate(targets.values(), start=1):
        for k in tgt.coils:
            arrays[tgt.quantity][:, k, tgt.magnet] += tgt.scale * values[:, c] / current
            filled.add(f"coil{k + 1}.magnet{tgt.magnet + 1}.{tgt.quantity}")
    if not any(a.any() for a in arrays.values()):
        # Zero everywhere (mapped columns of zeros, or scales that cancel): such a
        # table actuates nothing, so it is refused rather than written.
        raise MaxwellFormatError(
            f"{path}: the mapped columns ({', '.join(targets)}) give zero force and torque "
            "at every angle; map the columns that hold the magnets' loads"
        )
    s = np.asarray(capsule.magnet_axial_positions)
    rx = s[None, :] * np.cos(theta)[:, None]
    rz = s[None, :] * np.sin(theta)[:, None]
    fx, fz, ty = arrays["Fx"], arrays["Fz"], arrays["Ty"]
    tau = (ty + rx[:, None, :] * fz - rz[:, None, :] * fx).sum(axis=2)
    unmapped = [
        f"coil{k + 1}.magnet{j + 1}.{q}"
        for k in range(N_COILS)
        for j in range(N_MAGNETS)
        for q in ("Fx", "Fz", "Ty")
        if f"coil{k + 1}.magnet{j + 1}.{q}" not in filled
    ]
    suffixes = sorted({columns[c].suffix for c in targets if columns[c].suffix})
    provenance = {
        "source": f"ANSYS Maxwell export {path.name}",
        "angle_column": f"{angle.name} [{angle.unit}]",
        "mapping": ", ".join(
            f"{c} [{columns[c].unit}] -> {'+'.join(str(k + 1) for k in t.coils)}."
            f"magnet{t.magnet + 1}.{t.quantity} x {t.scale:g}"
            for c, t in targets.items()
        ),
        "solution": "; ".join(suffixes) or "not given",
        "excitation_current_A": f"{current:g}",
        "unmapped_zero": ", ".join(unmapped) or "none",
        "tau": "computed: sum_j Ty_j + r_jx F_jz - r_jz F_jx with r_j = s_j e(theta), "
        f"s = {s[0]:.6g}, {s[1]:.6g} m",
    }
    try:
        return ActuationTable(theta, fx, fz, ty, tau, provenance)
    except TableError as exc:
        raise MaxwellFormatError(f"{path}: {exc}") from None


def _need(path: Path, line: int, columns: Mapping[str, Column], name: str) -> Column:
    if name not in columns:
        raise MaxwellFormatError(
            f"{path}:{line}: missing column {name!r} (columns: {', '.join(columns)})"
        )
    return columns[name]
