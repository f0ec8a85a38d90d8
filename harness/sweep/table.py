"""The results table of a sweep, written as the cells complete: Parquet (pyarrow) and CSV.

Layout of the output folder::

    sweep.json          the settings and columns the table was made with
    results.parquet     every finished cell (written when the sweep ends)
    results.csv         the same rows, appended as each cell completes
    parts/part-*.parquet  rows not yet merged into results.parquet

Each part is a complete Parquet file, written atomically every few rows or seconds, so
an interrupted sweep loses at most the rows of the last unwritten part; the Parquet
files are what a rerun reads (the CSV is rewritten from them when a sweep starts). A
cell's row is identified by its key (``cell``); a later row of the same cell (a failed
cell run again) replaces the earlier one.
"""

from __future__ import annotations

import json
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.csv as pacsv
import pyarrow.parquet as pq

from capsule_cosim.harness.master import UserError
from capsule_cosim.harness.workspace import atomic_path

TABLE = "results.parquet"
CSV = "results.csv"
SETTINGS = "sweep.json"
PARTS = "parts"
FLUSH_ROWS = 32
"""Rows per Parquet part at most."""
FLUSH_S = 10.0
"""Longest wait before pending rows are written as a part, s."""
ARROW_TYPES = {
    "string": pa.string(),
    "int64": pa.int64(),
    "float64": pa.float64(),
    "bool": pa.bool_(),
}


def schema(columns: Sequence[tuple[str, str]]) -> pa.Schema:
    """The Arrow schema of ``(column, type)`` pairs (every column nullable)."""
    return pa.schema([pa.field(n, ARROW_TYPES[t]) for n, t in columns])


def _write_atomic_parquet(table: pa.Table, path: Path) -> None:
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp)


def _write_atomic_csv(table: pa.Table, path: Path) -> None:
    with atomic_path(path) as tmp:
        pacsv.write_csv(table, tmp)


class ResultStore:
    """Rows of one sweep's output folder, read back on a rerun and appended as cells finish.

    Parameters
    ----------
    out : Path
        Output folder (made if missing).
    columns : sequence of (str, str)
        The table's columns and types (:func:`capsule_cosim.harness.sweep.cells.columns`).
    settings : mapping
        What the cells share (stop time, backend, exchange, variant, metrics); a folder
        holding a sweep made with other settings or columns is refused.
    """

    def __init__(
        self, out: Path, columns: Sequence[tuple[str, str]], settings: Mapping[str, Any]
    ) -> None:
        self.out = Path(out)
        self.schema = schema(columns)
        self.names = [n for n, _ in columns]
        self.settings: dict[str, Any] = {
            "settings": dict(settings),
            "columns": [list(c) for c in columns],
        }
        self.previous: dict[str, Any] = {}
        self.pending: list[dict[str, Any]] = []
        self.rows: dict[str, dict[str, Any]] = {}
        self.last_flush = time.monotonic()
        self._part = 0

    @property
    def parts(self) -> Path:
        """Folder of the Parquet parts."""
        return self.out / PARTS

    def open(self, scenarios: Mapping[str, str] | None = None) -> dict[str, dict[str, Any]]:
        """Check the folder's settings, read its rows, rewrite its CSV; the rows by cell.

        Parameters
        ----------
        scenarios : mapping, optional
            Scenario -> digest of what this run ships; recorded in ``sweep.json`` for a
            scenario the folder's rows did not run yet (the digests its rows ran with
            stay; the previous record is readable as :attr:`previous`).

        Raises
        ------
        UserError
            The folder holds a sweep made with other settings or columns, or its files
            do not read.
        """
        self.out.mkdir(parents=True, exist_ok=True)
        self.parts.mkdir(exist_ok=True)
        path = self.out / SETTINGS
        if path.is_file():
            try:
                held = json.loads(path.read_text())
            except ValueError as exc:
                raise UserError(f"file {path}: not JSON: {exc}") from None
            if {k: held.get(k) for k in self.settings} != self.settings:
                raise UserError(f"--out {self.out}: {_difference(held, self.settings)}")
            self.previous = held
        files = [self.out / TABLE] if (self.out / TABLE).is_file() else []
        parts = sorted(self.parts.glob("part-*.parquet"))
        for f in [*files, *parts]:
            try:
                table = pq.read_table(f, schema=self.schema)
            except (OSError, pa.ArrowInvalid) as exc:
                raise UserError(f"file {f}: unreadable results: {exc}") from None
            for row in table.to_pylist():
                self.rows[row["cell"]] = row
        # The digests of the bytes the folder's first rows ran with stay recorded while
        # those rows are in it, so that every later run notes a change, not just the first.
        held_digests, given = self.previous.get("scenarios", {}), dict(scenarios or {})
        digests = {**given, **held_digests} if self.rows else {**held_digests, **given}
        record = {**self.settings, "scenarios": digests}
        # Atomic, as the parts: a kill while writing must not leave a folder whose
        # settings no longer read (every rerun into it would be refused).
        with atomic_path(path) as tmp:
            tmp.write_text(json.dumps(record, indent=2) + "\n")
        numbers = [int(p.stem.split("-")[1]) for p in parts]
        self._part = max(numbers, default=0)
        _write_atomic_csv(self.table(), self.out / CSV)
        return dict(self.rows)

    def table(self, order: Sequence[str] = ()) -> pa.Table:
        """Every row: those of ``order`` (cell keys) first in that order, then the others."""
        rank = {k: i for i, k in enumerate(order)}
        keys = sorted(self.rows, key=lambda k: (rank.get(k, len(rank)), k))
        rows = [{n: self.rows[k].get(n) for n in self.names} for k in keys]
        return pa.Table.from_pylist(rows, schema=self.schema)

    def add(self, row: Mapping[str, Any]) -> None:
        """Record a finished cell: appended to the CSV now, to the Parquet parts soon."""
        clean = {n: row.get(n) for n in self.names}
        self.rows[str(clean["cell"])] = clean
        self.pending.append(clean)
        one = pa.Table.from_pylist([clean], schema=self.schema)
        with open(self.out / CSV, "ab") as f:
            pacsv.write_csv(one, f, pacsv.WriteOptions(include_header=False))
        if len(self.pending) >= FLUSH_ROWS or time.monotonic() - self.last_flush >= FLUSH_S:
            self.flush()

    def flush(self) -> None:
        """Write the pending rows as one Parquet part."""
        self.last_flush = time.monotonic()
        if not self.pending:
            return
        self._part += 1
        table = pa.Table.from_pylist(self.pending, schema=self.schema)
        _write_atomic_parquet(table, self.parts / f"part-{self._part:06d}.parquet")
        self.pending = []

    def finish(self, order: Sequence[str] = ()) -> pa.Table:
        """Merge every row into ``results.parquet`` and ``results.csv``; remove the parts."""
        self.flush()
        table = self.table(order)
        _write_atomic_parquet(table, self.out / TABLE)
        _write_atomic_csv(table, self.out / CSV)
        for p in self.parts.glob("part-*.parquet"):
            p.unlink()
        self._part = 0
        return table


def _difference(held: Mapping[str, Any], wanted: Mapping[str, Any]) -> str:
    """One line on how the folder's sweep differs from this one."""
    for key in sorted(set(held.get("settings", {})) | set(wanted["settings"])):
        a, b = held.get("settings", {}).get(key), wanted["settings"].get(key)
        if a != b:
            return (
                f"holds a sweep with {key} = {a!r}, this spec has {b!r}; "
                "use another folder or remove it"
            )
    return "holds a sweep with other columns (axes); use another folder or remove it"


def read_results(out: Path) -> pa.Table:
    """The results table of a finished sweep's folder.

    Raises
    ------
    UserError
        No readable ``results.parquet`` in ``out``.
    """
    path = Path(out) / TABLE
    try:
        return pq.read_table(path)
    except (OSError, pa.ArrowInvalid) as exc:
        raise UserError(f"file {path}: no readable sweep results: {exc}") from None
