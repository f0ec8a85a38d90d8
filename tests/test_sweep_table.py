"""The sweep's results table: incremental Parquet parts and CSV, reread after an interruption."""

from __future__ import annotations

from pathlib import Path

import pyarrow.csv as pacsv
import pyarrow.parquet as pq
import pytest

from capsule_cosim.harness.master import UserError
from capsule_cosim.harness.sweep import table
from capsule_cosim.harness.sweep.table import ResultStore

COLUMNS = [
    ("cell", "string"),
    ("plant.alpha", "float64"),
    ("settling_time_s", "float64"),
    ("settled", "bool"),
    ("status", "string"),
    ("error", "string"),
]
SETTINGS = {"stop_time_s": "2", "backend": "inprocess"}


def row(cell: str, alpha: float, ts: float | None, status: str = "ok") -> dict[str, object]:
    return {
        "cell": cell,
        "plant.alpha": alpha,
        "settling_time_s": ts,
        "settled": ts is not None,
        "status": status,
        "error": None if status == "ok" else "boom",
        "not a column": 1,
    }


def test_rows_survive_an_interruption_up_to_the_last_part(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(table, "FLUSH_ROWS", 2)
    store = ResultStore(tmp_path, COLUMNS, SETTINGS)
    assert store.open() == {}
    for r in (row("a", 0.9, 3.5), row("b", 1.0, None), row("c", 1.1, 2.0)):
        store.add(r)
    # the CSV has every row at once; the Parquet part only the first two
    assert pacsv.read_csv(tmp_path / "results.csv").num_rows == 3
    assert [p.name for p in (tmp_path / "parts").iterdir()] == ["part-000001.parquet"]
    # the process dies here: no finish()
    again = ResultStore(tmp_path, COLUMNS, SETTINGS)
    rows = again.open()
    assert sorted(rows) == ["a", "b"]
    assert rows["b"] == {
        "cell": "b",
        "plant.alpha": 1.0,
        "settling_time_s": None,
        "settled": False,
        "status": "ok",
        "error": None,
    }
    assert pacsv.read_csv(tmp_path / "results.csv").column("cell").to_pylist() == ["a", "b"]
    again.add(row("b", 1.0, 4.0))  # a cell run again replaces its row
    again.add(row("d", 1.2, None, "failed"))
    done = again.finish(order=["d", "b", "a"])
    assert done.column("cell").to_pylist() == ["d", "b", "a"]
    assert list((tmp_path / "parts").iterdir()) == []
    final = pq.read_table(tmp_path / "results.parquet").to_pylist()
    assert final == done.to_pylist()
    assert final[1]["settling_time_s"] == 4.0 and final[0]["error"] == "boom"
    assert pacsv.read_csv(tmp_path / "results.csv").num_rows == 3


def test_a_folder_of_another_sweep_is_refused(tmp_path: Path) -> None:
    store = ResultStore(tmp_path, COLUMNS, SETTINGS)
    store.open()
    store.finish()
    other = ResultStore(tmp_path, COLUMNS, {**SETTINGS, "stop_time_s": "20"})
    with pytest.raises(UserError, match="holds a sweep with stop_time_s = '2', this spec has '20'"):
        other.open()
    fewer = ResultStore(tmp_path, COLUMNS[:-1], SETTINGS)
    with pytest.raises(UserError, match="other columns"):
        fewer.open()


def test_scenario_digests_are_recorded_and_kept(tmp_path: Path) -> None:
    # No rows yet: the digest of the latest run is the folder's.
    ResultStore(tmp_path / "empty", COLUMNS, SETTINGS).open({"a": "1"})
    ResultStore(tmp_path / "empty", COLUMNS, SETTINGS).open({"a": "2"})
    store = ResultStore(tmp_path / "empty", COLUMNS, SETTINGS)
    store.open()
    assert store.previous["scenarios"] == {"a": "2"}
    # With rows, the digests they ran with stay, through every later run; a scenario new
    # to the folder is added.
    first = ResultStore(tmp_path, COLUMNS, SETTINGS)
    first.open({"a": "1"})
    first.add(row("c1", 1.0, 0.5))
    first.finish()
    for _ in range(2):
        later = ResultStore(tmp_path, COLUMNS, SETTINGS)
        later.open({"a": "2", "b": "3"})
        later.finish()
    final = ResultStore(tmp_path, COLUMNS, SETTINGS)
    final.open()
    assert final.previous["scenarios"] == {"a": "1", "b": "3"}
