"""What ``capsule-cosim analyze``'s README and docs/analysis.md say about its tables
holds for the tables the analysis writes."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from capsule_cosim.harness import analysis as an
from capsule_cosim.harness.analysis.outputs import README
from capsule_cosim.harness.analysis.tables import PAPER_DELAY_SEARCH_S, write_csv

DOCS = Path(__file__).resolve().parents[1] / "docs" / "analysis.md"


def test_readme_names_what_a_saddle_row_holds(tmp_path: Path) -> None:
    """At 90 deg the diagonal pair is real (a saddle): the README says what its wn and
    zeta cells then hold."""
    (point,) = [p for p in an.operating_points(np.radians([90.0])) if p.mode == "diagonal"]
    assert math.isnan(point.wn)
    with write_csv(tmp_path / "op.csv", [point.row()]).open() as fh:
        (row,) = csv.DictReader(fh)
    text = " ".join(README.split())
    assert f"`wn_rad_s` and `zeta` of the pitch pair ({row['wn_rad_s']} when the pair is real" in (
        text
    )


def test_readme_names_the_search_limit_column_not_a_default() -> None:
    """``--max-delay-s`` changes the paper cases' search limit: the README points at the
    column that records it."""
    assert f"{PAPER_DELAY_SEARCH_S:g} s" not in README
    assert "searched up to `delay_search_max_s`" in " ".join(README.split())


def test_docs_path_gain_of_the_camera_30_hz_case_is_the_prediction_s() -> None:
    pred = an.predict_settling(an.paper_case("mpc_cam30"))
    text = " ".join(DOCS.read_text().split())
    assert f"({pred.path_gain:.2f} for camera 30 Hz)" in text
