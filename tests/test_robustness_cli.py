"""``capsule-cosim robustness``: the summary judges every table in the folder."""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

import pytest

from capsule_cosim.harness.cli import robustness as cli

COMMITTED = Path(__file__).resolve().parents[1] / "docs" / "robustness"


def test_a_partial_rerun_keeps_the_verdicts_of_the_other_tables(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    shutil.copy(COMMITTED / "targets.csv", tmp_path / "targets.csv")
    ran: list[str] = []

    def fake_run(name: str, out: Path, jobs: int = 1) -> Path:
        ran.append(name)
        return Path(shutil.copy(COMMITTED / f"{name}.csv", out / f"{name}.csv"))

    monkeypatch.setattr(cli, "run_sweep", fake_run)
    args = argparse.Namespace(out=tmp_path, only=["exchange"], jobs=1)
    assert cli.main(args) == 0
    assert ran == ["exchange"]
    rows = (tmp_path / "summary.md").read_text().splitlines()[2:]
    assert [r.split("|")[1].strip() for r in rows] == ["exchange", "targets"]
    committed = (COMMITTED / "summary.md").read_text()
    for row in rows:  # the same verdicts and figures as the full run's
        assert row in committed


def test_an_interrupted_run_keeps_the_verdicts_of_the_finished_sweeps(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def fake_run(name: str, out: Path, jobs: int = 1) -> Path:
        if name == "substep":
            raise KeyboardInterrupt  # Ctrl-C during the second sweep
        return Path(shutil.copy(COMMITTED / f"{name}.csv", out / f"{name}.csv"))

    monkeypatch.setattr(cli, "run_sweep", fake_run)
    args = argparse.Namespace(out=tmp_path, only=["exchange", "substep"], jobs=1)
    with pytest.raises(KeyboardInterrupt):
        cli.main(args)
    rows = (tmp_path / "summary.md").read_text().splitlines()[2:]
    assert [r.split("|")[1].strip() for r in rows] == ["exchange"]


def test_only_needs_a_sweep_name(capsys: pytest.CaptureFixture[str]) -> None:
    from capsule_cosim.harness.cli.main import main

    with pytest.raises(SystemExit) as exit_:
        main(["robustness", "--only", "--out", "x"])
    assert exit_.value.code == 2
    assert "argument --only: expected at least one argument" in capsys.readouterr().err
