"""A CG solve of the FE model that stops short of its tolerance is refused, never a table.

NGSolve's CG solver returns its last iterate at the iteration limit without a word;
:func:`components.magnetics.fe_model.require_converged` reads its residuals. No FE
solve runs here (the solve itself is checked in ``test_lut_fe.py``).
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from capsule_cosim.components.magnetics import fe_model
from capsule_cosim.harness.cli.main import main


def test_a_solve_within_its_tolerance_passes() -> None:
    fe_model.require_converged([1.0, 1e-3, 1e-10], 1e-9, "coil 1")
    fe_model.require_converged([0.0], 1e-9, "coil 1")  # zero right-hand side: exact
    fe_model.require_converged([], 1e-9, "coil 1")


@pytest.mark.parametrize("last", [1e-6, math.nan, math.inf])
def test_a_solve_short_of_its_tolerance_is_refused(last: float) -> None:
    with pytest.raises(fe_model.SolverFailedError, match="FE solve of coil 3: CG stopped after 3"):
        fe_model.require_converged([2.0, 1e-2, last], 1e-9, "coil 3")


def test_lut_generate_names_a_failed_solve_in_one_line(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    def fail(*args: object, **kwargs: object) -> None:
        fe_model.require_converged([1.0, 0.5], 1e-9, "coil 2")

    monkeypatch.setattr(fe_model, "generate_table", fail)
    out = tmp_path / "table.csv"
    assert main(["lut", "generate", "--coarse", "--out", str(out)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        "capsule-cosim lut: error: FE solve of coil 2: CG stopped after 2 iterations at "
        "relative residual 0.5, above its tolerance 1e-09"
    ]
    assert not out.exists()
