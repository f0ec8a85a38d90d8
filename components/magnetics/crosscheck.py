"""Independent cross-check of the FE table: magpylib + a method-of-moments soft-iron model.

Method (independent of the FE model in field solution *and* load integration):

* windings: ``n_radial x n_axial`` coaxial circular current loops (magpylib ``Circle``,
  exact Biot-Savart), each carrying ``N I / (n_radial n_axial)``, filling the bobbin
  window;
* soft-iron cores: the cylinder (bobbin ID x bobbin length) and the cone, the cone as a
  stack of ``n_cone_slices`` coaxial cylinders of equal volume to the frustum slices;
  every body cut into uniformly polarised cells and solved for the induced polarisation
  by ``magpylib_material_response.demag.apply_demag`` (susceptibility ``mu_r - 1``, the
  field of each cell taken at the centres of the others);
* magnets: magpylib ``Cylinder`` targets (uniform polarisation ``Br`` along e(theta)),
  force and torque about their centres by ``magpylib.getFT`` (dipole meshing of the
  target, finite-difference field gradient).

Geometry and conventions as in :mod:`components.magnetics.fe_model`. Imports of magpylib
are inside the functions (it is a development-only dependency).
"""

from __future__ import annotations

import numpy as np

from components.actuation import N_COILS
from components.geometry import (
    CapsuleGeometry,
    CoilGeometry,
    body_axis,
    coil_axes,
    coil_tip_positions,
    workspace_center,
)


def _rotation_to(axis: np.ndarray) -> object:
    from scipy.spatial.transform import Rotation

    z = np.array([0.0, 0.0, 1.0])
    rot, _ = Rotation.align_vectors([axis], [z])
    return rot


def build_coil(
    k: int,
    capsule: CapsuleGeometry,
    coils: CoilGeometry,
    n_radial: int = 4,
    n_axial: int = 20,
    n_cone_slices: int = 10,
) -> tuple[list[object], list[object]]:
    """Current loops and unmeshed iron bodies of coil ``k`` (0-based) at 1 A.

    Returns
    -------
    loops, iron : lists of magpylib objects
        The winding loops and the iron bodies (cone slices and rod), in metres.
    """
    import magpylib as magpy

    tips = coil_tip_positions(capsule, coils)
    w = workspace_center(capsule, coils)
    out2 = (tips[k] - w) / np.linalg.norm(tips[k] - w)
    out = np.array([out2[0], 0.0, out2[1]])
    tip = np.array([tips[k][0], 0.0, tips[k][1]])
    ax2 = coil_axes(capsule, coils)[k]
    ax = np.array([ax2[0], 0.0, ax2[1]])
    rot_out = _rotation_to(out)
    rot_ax = _rotation_to(ax)
    base = tip + coils.cone_height * out
    r_in = coils.bobbin_inner_diameter / 2
    r_out = coils.bobbin_outer_diameter / 2
    loops = []
    current = coils.turns / (n_radial * n_axial)
    radii = r_in + (np.arange(n_radial) + 0.5) * (r_out - r_in) / n_radial
    zs = (np.arange(n_axial) + 0.5) * coils.bobbin_length / n_axial
    for z in zs:
        for r in radii:
            loops.append(
                magpy.current.Circle(
                    current=current,
                    diameter=2 * r,
                    position=base + z * out,
                    orientation=rot_ax,
                )
            )
    sq = np.sqrt(np.pi)  # side of the square of equal area to a disc of unit radius
    iron = [
        magpy.magnet.Cuboid(
            polarization=(0.0, 0.0, 0.0),
            dimension=(sq * r_in, sq * r_in, coils.bobbin_length),
            position=base + 0.5 * coils.bobbin_length * out,
            orientation=rot_out,
        )
    ]
    rb = coils.cone_base_diameter / 2
    rt = coils.cone_tip_diameter / 2
    hs = coils.cone_height / n_cone_slices
    for i in range(n_cone_slices):
        # slice i from the tip: radii ra -> rb_i; equal-volume cylinder radius
        ra = rt + (rb - rt) * i / n_cone_slices
        rc = rt + (rb - rt) * (i + 1) / n_cone_slices
        r_eq = np.sqrt((ra**2 + ra * rc + rc**2) / 3)
        iron.append(
            magpy.magnet.Cuboid(
                polarization=(0.0, 0.0, 0.0),
                dimension=(sq * r_eq, sq * r_eq, hs),
                position=tip + (i + 0.5) * hs * out,
                orientation=rot_out,
            )
        )
    return loops, iron


def crosscheck_loads(
    theta_rad: np.ndarray,
    capsule: CapsuleGeometry | None = None,
    coils: CoilGeometry | None = None,
    cells_per_core: int = 300,
    n_cone_slices: int = 10,
    target_meshing: int = 64,
) -> dict[str, np.ndarray]:
    """Per-ampere loads by the magpylib method-of-moments model.

    Parameters
    ----------
    theta_rad : ndarray, shape (n,)
        Pitch angles, rad.
    capsule, coils : geometry dataclasses
        Defaults: the paper's values.
    cells_per_core : int
        Target number of polarisation cells per core (rod and cone together).
    n_cone_slices : int
        Cylinders approximating each cone.
    target_meshing : int
        Cells of each magnet in ``getFT``.

    Returns
    -------
    dict
        ``force`` (n, 4, 2, 3) N/A, ``pitch_torque`` (n, 4, 2) N m/A (direct torque as a
        pitch moment), ``tau`` (n, 4) N m/A about P, ``field_at_center`` (4, 3) T/A.
    """
    import magpylib as magpy
    from magpylib_material_response.demag import apply_demag
    from magpylib_material_response.meshing import mesh_all

    capsule = capsule or CapsuleGeometry()
    coils = coils or CoilGeometry()
    theta_rad = np.asarray(theta_rad, dtype=float)
    chi = coils.core_relative_permeability - 1.0
    mag = capsule.magnet
    s = np.asarray(capsule.magnet_axial_positions)
    # cells split between the rod and cone slices by volume, by mesh_all
    all_loops = []
    all_iron = []
    for k in range(N_COILS):
        loops, iron = build_coil(k, capsule, coils, n_cone_slices=n_cone_slices)
        all_loops.append(loops)
        all_iron.append(iron)
    # one iron collection for all four cores (the unpowered cores are present in every
    # excitation, as in the FE model); demag solved once per powered coil
    targets = []
    for th in theta_rad:
        e2 = body_axis(float(th))
        e3 = np.array([e2[0], 0.0, e2[1]])
        rot = _rotation_to(e3)
        for sj in s:
            targets.append(
                magpy.magnet.Cylinder(
                    polarization=(0.0, 0.0, mag.remanence),
                    dimension=(mag.diameter, mag.length),
                    position=sj * e3,
                    orientation=rot,
                )
            )
    n = theta_rad.shape[0]
    force = np.empty((n, N_COILS, 2, 3))
    torque = np.empty((n, N_COILS, 2, 3))
    w = workspace_center(capsule, coils)
    b_w = np.empty((N_COILS, 3))
    for k in range(N_COILS):
        iron_meshed = mesh_all(
            magpy.Collection(*[b.copy() for iron in all_iron for b in iron]),
            target_elems=cells_per_core * N_COILS,
            min_elems=4,
        )
        iron_meshed.susceptibility = chi
        coll = magpy.Collection(magpy.Collection(*all_loops[k]), iron_meshed)
        demag = apply_demag(coll)
        b_w[k] = magpy.getB(demag, np.array([w[0], 0.0, w[1]]))
        f, t = magpy.getFT(demag, targets, meshing=target_meshing)
        force[:, k] = np.asarray(f).reshape(n, 2, 3)
        torque[:, k] = np.asarray(t).reshape(n, 2, 3)
    pitch = -torque[..., 1]
    rx = s[None, :] * np.cos(theta_rad)[:, None]
    rz = s[None, :] * np.sin(theta_rad)[:, None]
    tau = (pitch + rx[:, None, :] * force[..., 2] - rz[:, None, :] * force[..., 0]).sum(axis=2)
    return {"force": force, "pitch_torque": pitch, "tau": tau, "field_at_center": b_w}
