"""Cross-check of the FE model by independent magpylib models."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from capsule_cosim.components.actuation import load_table
from capsule_cosim.components.geometry import CoilGeometry

pytest.importorskip("magpylib")
pytest.importorskip("magpylib_material_response")
pytest.importorskip("ngsolve")

from capsule_cosim.components.magnetics import crosscheck, fe_model

#: Air cores, end to end (field, loads, conventions): magpylib's Biot-Savart is exact
#: for the loops, so the gap is the FE discretisation (coarse mesh) plus the loop
#: discretisation of the winding. Measured 0.5-1.2 %; 3 % relative to each quantity's
#: maximum over the grid.
TOL_AIR = 0.03
#: Soft iron, field at W: Newell MoM converges slowly from below for a long mu_r = 1000
#: rod (measured -9 % at 438 cells, -5 % at 1473, -3.5 % at 2832): the FE value must lie
#: above the coarse MoM value and within 12 % of it.
TOL_IRON = 0.12


@pytest.mark.slow
@pytest.mark.fea
def test_air_core_fe_matches_biot_savart() -> None:
    coils = CoilGeometry(core_relative_permeability=1.0)
    th = np.radians([0.0, 30.0, 60.0, 90.0])
    settings = dataclasses.replace(
        fe_model.COARSE, fine_h=6e-3, iron_h=10e-3, coil_h=12e-3, air_h=150e-3
    )
    fe = fe_model.generate_table(coils=coils, settings=settings, theta_rad=th)
    mp = crosscheck.air_core_loads(th, coils=coils)
    b_fe, b_mp = fe.field_at_center, mp["field_at_center"]
    assert np.abs(b_fe - b_mp).max() < TOL_AIR * np.abs(b_mp).max()
    scale = np.abs(mp["tau"]).max(axis=0)
    assert np.all(np.abs(fe.table.tau - mp["tau"]).max(axis=0) < TOL_AIR * scale)
    f_fe, f_mp = fe.loads.force, mp["force"]
    assert np.abs(f_fe - f_mp).max() < TOL_AIR * np.abs(f_mp).max()
    assert (
        np.abs(fe.loads.pitch_torque - mp["pitch_torque"]).max()
        < TOL_AIR * np.abs(mp["pitch_torque"]).max()
    )


@pytest.mark.slow
def test_iron_core_field_brackets_the_fe_value() -> None:
    ref = load_table().provenance["field_at_W_per_A_mT"]
    coil1 = ref.split()[0].split("=")[1].strip("()").split(",")
    b_fe = np.linalg.norm([float(v) for v in coil1]) * 1e-3
    b_mom = float(np.linalg.norm(crosscheck.iron_core_field(0, n_cone_slices=6, cells_across=2)))
    assert b_mom < b_fe * 1.005
    assert b_fe - b_mom < TOL_IRON * b_fe
