"""Behaviour of the committed default actuation table and of its interpolation."""

from __future__ import annotations

import importlib.metadata
import math
import re
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
from packaging.requirements import Requirement

from capsule_cosim.components.actuation import TorqueMap, load_table
from capsule_cosim.components.geometry import CapsuleGeometry
from capsule_cosim.harness.cli import main as cli

G = 9.81
DIAG = (1.0, 0.0, 1.0, 0.0)
ALL4 = (1.0, 1.0, 1.0, 1.0)


@pytest.fixture(scope="module")
def tmap() -> TorqueMap:
    return TorqueMap(load_table())


def test_grid_covers_paper_range() -> None:
    t = load_table()
    deg = np.degrees(t.theta_rad)
    assert deg[0] == pytest.approx(0.0) and deg[-1] == pytest.approx(90.0)
    assert np.all(np.diff(deg) <= 5.0 + 1e-9)
    for key in ("solver", "dofs", "wall_time_s", "mesh", "date", "assumptions"):
        assert key in t.provenance


def test_diagonal_pair_holds_30deg_in_restoring_equilibrium(tmap: TorqueMap) -> None:
    cap = CapsuleGeometry()
    mgl = cap.mass * G * cap.com_distance
    th = math.radians(30.0)
    tau_diag = tmap.torque(th, DIAG)
    i0 = mgl * math.cos(th) / tau_diag
    assert 0.0 < i0 <= 1.0
    dtau = sum(d * c for d, c in zip(tmap.dtau_per_amp(th), DIAG, strict=True))
    stiffness = i0 * dtau + mgl * math.sin(th)  # d/dtheta [i0 tau - m g L cos]
    assert stiffness < 0.0


def test_vertical_mode_field_and_fy() -> None:
    t = load_table()
    angle = float(t.provenance["field_at_W_all_four_deg"])
    assert abs(angle - 90.0) < 5.0  # predominantly vertical
    assert float(t.provenance["fy_ratio_vertical"]) < 0.02  # |F_y| negligible


def test_vertical_mode_torque_drives_towards_upright(tmap: TorqueMap) -> None:
    # a vertical field turns the magnets (moment along +e) towards theta = 90 deg
    for deg in (10.0, 30.0, 60.0, 80.0):
        assert tmap.torque(math.radians(deg), ALL4) > 0.0


def test_interpolation_reproduces_grid(tmap: TorqueMap) -> None:
    t = tmap.table
    for r, th in enumerate(t.theta_rad):
        assert np.allclose(tmap.tau_per_amp(float(th)), t.tau[r], rtol=0, atol=1e-15)


def test_interpolation_is_c2(tmap: TorqueMap) -> None:
    spline = tmap._spline
    knots = tmap.table.theta_rad[1:-1]
    h = 1e-9
    for nu in (0, 1, 2):
        left = spline(knots - h, nu)
        right = spline(knots + h, nu)
        scale = np.abs(spline(tmap.table.theta_rad, nu)).max()
        assert np.abs(left - right).max() < 1e-5 * scale
    # the fast path agrees with scipy between the knots
    mid = 0.5 * (tmap.table.theta_rad[:-1] + tmap.table.theta_rad[1:])
    for th in mid:
        assert np.allclose(tmap.tau_per_amp(float(th)), spline(th), rtol=1e-12, atol=1e-16)
        assert np.allclose(tmap.dtau_per_amp(float(th)), spline(th, 1), rtol=1e-10, atol=1e-15)


def test_clamps_with_warning_outside_range() -> None:
    tmap = TorqueMap(load_table())
    with pytest.warns(RuntimeWarning, match="outside the table range"):
        below = tmap.tau_per_amp(-0.1)
    assert below == tmap.tau_per_amp(0.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert tmap.tau_per_amp(2.0) == tmap.tau_per_amp(math.pi / 2)
        assert tmap.dtau_per_amp(2.0) == (0.0, 0.0, 0.0, 0.0)
    with pytest.raises(ValueError):
        tmap.tau_per_amp(math.nan)


def test_generate_without_ngsolve_is_one_line(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setitem(sys.modules, "ngsolve", None)  # makes `import ngsolve` fail
    rc = cli.main(["lut", "generate", "--coarse", "--out", str(tmp_path / "t.csv")])
    assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "pip install -e '.[fea]'" in err[0]
    # An installed wheel has no checkout to install '.[fea]' from: the hint names the
    # requirement itself, the fea extra's own.
    fea = [
        r.split(";")[0].strip()
        for r in importlib.metadata.requires("capsule-cosim") or []
        if 'extra == "fea"' in r and r.startswith("ngsolve")
    ]
    assert len(fea) == 1
    wanted = Requirement(fea[0])
    named = re.search(r"pip install '(ngsolve[^']*)'", err[0])
    assert named is not None, err[0]
    got = Requirement(named.group(1))
    assert (got.name, got.specifier) == (wanted.name, wanted.specifier)


@pytest.mark.parametrize("threads", ["0", "-3"])
def test_generate_refuses_threads_below_one(
    threads: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A thread count below one is refused in one line before NGSolve meshes: NGSolve
    fails on a negative count with a traceback, and 0 would silently mean the default."""
    out = tmp_path / "t.csv"
    rc = cli.main(["lut", "generate", "--coarse", "--threads", threads, "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2
    assert len(err) == 1 and f"--threads {threads}" in err[0] and "Traceback" not in err[0]
    assert not out.exists()


def test_a_bad_table_names_the_line_of_the_file(tmp_path: Path) -> None:
    """The line named is the file's, counting the provenance lines above the header."""
    from capsule_cosim.components.actuation import DEFAULT_TABLE_PATH, TableError

    lines = DEFAULT_TABLE_PATH.read_text().splitlines()
    header = next(n for n, line in enumerate(lines) if line.startswith("theta_rad"))
    assert header > 0  # provenance lines come first
    cells = lines[header + 3].split(",")
    cells[2] = "abc"
    lines[header + 3] = ",".join(cells)
    lines[header + 5] += ",1"
    bad = tmp_path / "table.csv"
    bad.write_text("\n".join(lines) + "\n")
    with pytest.raises(TableError, match=re.escape(f"{bad}:{header + 4}: column ")):
        load_table(bad)
    lines[header + 3] = lines[header + 2]
    bad.write_text("\n".join(lines) + "\n")
    with pytest.raises(TableError, match=re.escape(f"{bad}:{header + 6}: expected 29 cells")):
        load_table(bad)
