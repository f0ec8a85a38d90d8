"""The settling times README.md and docs/calibration.md quote for this master's
Gauss-Seidel order are the committed ``docs/robustness/exchange.csv``'s, rounded as the
summary rounds them (two decimals)."""

from __future__ import annotations

import csv
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LABELS = {
    "on-off": "onoff",
    "MPC, camera 30 Hz": "mpc_cam30",
    "MPC + EKF, camera 1 Hz": "mpc_ekf_cam1",
    "MPC, camera 5 Hz": "mpc_cam5",
}


def _gauss_seidel() -> dict[tuple[str, str], str]:
    """(strategy, maneuver) -> the settling time as the docs write it."""
    with (ROOT / "docs" / "robustness" / "exchange.csv").open(newline="") as fh:
        return {
            (r["strategy"], r["maneuver"]): (
                "not settled"
                if r["settling_time_s"] == ""
                else f"{float(r['settling_time_s']):.2f}"
            )
            for r in csv.DictReader(fh)
            if r["exchange"] == "gauss-seidel"
        }


@pytest.mark.parametrize("doc", ["README.md", "docs/calibration.md"])
def test_the_results_table_quotes_the_committed_runs(doc: str) -> None:
    committed = _gauss_seidel()
    rows = re.findall(
        r"^\| ([^|]+?) \| ([^|]+?) \| ([^|]+?) \| [^|]+ \|$", (ROOT / doc).read_text(), re.M
    )
    quoted = {
        (LABELS[label], maneuver): value.removesuffix(" s")
        for label, *values in rows
        if label in LABELS
        for maneuver, value in zip(("0to30", "90to30"), values, strict=True)
    }
    assert len(quoted) == 8
    assert quoted == {k: committed[k] for k in quoted}


def test_the_four_engines_row_quotes_the_committed_gauss_seidel_runs() -> None:
    committed = _gauss_seidel()
    text = " ".join((ROOT / "docs" / "calibration.md").read_text().split())
    row = text.split("| four engines", 1)[1].split(" | holds |", 1)[0]
    cam30 = re.search(r"camera 30 Hz: (\S+) / .*? from 0 deg, (\S+) / .*? from 90 deg", row)
    cam5 = re.search(r"camera 5 Hz from 90 deg (\S+) s Gauss-Seidel", row)
    ekf = re.search(r"the EKF from 90 deg (\S+) /", row)
    assert cam30 and cam5 and ekf
    assert cam30.groups() == (committed["mpc_cam30", "0to30"], committed["mpc_cam30", "90to30"])
    assert cam5.group(1) == committed["mpc_cam5", "90to30"]
    assert ekf.group(1) == committed["mpc_ekf_cam1", "90to30"]
