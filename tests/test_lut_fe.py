"""Coarse FE run of the magnetic model against the committed table (needs NGSolve)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from capsule_cosim.components.actuation import ActuationTable, load_table
from capsule_cosim.components.geometry import CapsuleGeometry

pytest.importorskip("ngsolve")

from capsule_cosim.components.magnetics import fe_model
from capsule_cosim.components.magnetics.loads import magnet_loads

#: Coarse vs committed (full-mesh) table: per coil, max deviation relative to the
#: largest magnitude of the quantity over the grid. Measured 0.2 % on tau; 2 % allows
#: for mesh-generator differences between platforms yet catches any modelling change.
TOL_TAU = 0.02
TOL_FORCE = 0.03


# Every test here uses the coarse FE solve (about a minute).
pytestmark = [pytest.mark.slow, pytest.mark.fea]


@pytest.fixture(scope="module")
def coarse() -> fe_model.GenerationResult:
    committed = load_table()
    return fe_model.generate_table(
        settings=fe_model.COARSE, theta_rad=committed.theta_rad, label="coarse"
    )


def _rel(a: np.ndarray, b: np.ndarray, axis: tuple[int, ...]) -> np.ndarray:
    return np.abs(a - b).max(axis=axis) / np.abs(b).max(axis=axis)


def test_coarse_matches_committed_table(coarse: fe_model.GenerationResult) -> None:
    ref = load_table()
    got = coarse.table
    assert np.allclose(got.theta_rad, ref.theta_rad)
    assert np.all(_rel(got.tau, ref.tau, (0,)) < TOL_TAU)
    assert np.all(_rel(got.force_x, ref.force_x, (0, 2)) < TOL_FORCE)
    assert np.all(_rel(got.force_z, ref.force_z, (0, 2)) < TOL_FORCE)
    assert np.all(_rel(got.torque_y, ref.torque_y, (0, 2)) < TOL_FORCE)


def test_vertical_field_and_negligible_fy(coarse: fe_model.GenerationResult) -> None:
    assert abs(coarse.vertical_field_angle_deg() - 90.0) < 2.0
    assert coarse.fy_ratio_vertical() < 0.02
    # iron-cored coil: order 1.7 mT/A at W (an air core gives 0.06 mT/A)
    b = np.linalg.norm(coarse.field_at_center, axis=1)
    assert np.all((b > 1.0e-3) & (b < 3.0e-3))


def test_dipole_limit_of_the_loads(coarse: fe_model.GenerationResult) -> None:
    """The surface-charge integration against m x B and (m . grad) B at the centre.

    Same FE field, independent integration. The dipole limit ignores the finite size
    of the magnet, and its force needs the field gradient, which on the coarse mesh
    (piecewise-linear B, 4 mm elements) is differenced over 1 mm. Measured: tau and
    direct torque within 10 %, forces 12-19 %, relative to their maxima; tolerances
    10 % and 25 %.
    """
    cap = CapsuleGeometry()
    th = coarse.table.theta_rad
    m = cap.magnet.moment
    h = 0.5e-3
    n = th.shape[0]
    fx = np.empty((n, 4, 2))
    fz = np.empty((n, 4, 2))
    ty = np.empty((n, 4, 2))
    sol = coarse.solution
    for r, t in enumerate(th):
        e = np.array([math.cos(t), 0.0, math.sin(t)])
        for j, s in enumerate(cap.magnet_axial_positions):
            c = s * e
            b0 = sol(c[None, :])[:, 0]
            bp = sol((c + h * e)[None, :])[:, 0]
            bm = sol((c - h * e)[None, :])[:, 0]
            grad = (bp - bm) / (2 * h)  # (m . grad) B = |m| dB/de
            fx[r, :, j] = m * grad[:, 0]
            fz[r, :, j] = m * grad[:, 2]
            ty[r, :, j] = m * (e[0] * b0[:, 2] - e[2] * b0[:, 0])
    s = np.asarray(cap.magnet_axial_positions)
    rx = s[None, :] * np.cos(th)[:, None]
    rz = s[None, :] * np.sin(th)[:, None]
    tau = (ty + rx[:, None, :] * fz - rz[:, None, :] * fx).sum(axis=2)
    got = coarse.table
    assert np.all(_rel(tau, got.tau, (0,)) < 0.10)
    assert np.all(_rel(ty, got.torque_y, (0, 2)) < 0.10)
    assert np.all(_rel(fx, got.force_x, (0, 2)) < 0.25)
    assert np.all(_rel(fz, got.force_z, (0, 2)) < 0.25)


def test_quadrature_is_converged(coarse: fe_model.GenerationResult) -> None:
    sol = coarse.solution
    cap = CapsuleGeometry()
    th = np.radians([0.0, 30.0, 60.0, 90.0])
    lo = magnet_loads(sol, cap, th, 4, n_r=6, n_phi=16)
    hi = magnet_loads(sol, cap, th, 4, n_r=10, n_phi=32)
    assert np.abs(lo.tau - hi.tau).max() < 0.005 * np.abs(hi.tau).max()


def test_table_round_trip(tmp_path: Path, coarse: fe_model.GenerationResult) -> None:
    path = tmp_path / "t.csv"
    coarse.table.to_csv(path)
    back = ActuationTable.from_csv(path)
    assert np.array_equal(back.tau, coarse.table.tau)
    assert back.provenance["dofs"] == coarse.table.provenance["dofs"]


def test_a_solve_stopped_at_its_iteration_limit_is_refused(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(fe_model, "CG_MAX_ITERATIONS", 3)
    with pytest.raises(fe_model.SolverFailedError, match="FE solve of coil 1: CG stopped after"):
        fe_model.solve_coil_fields(settings=fe_model.COARSE)
