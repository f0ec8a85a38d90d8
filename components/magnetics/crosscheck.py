"""Independent cross-checks of the FE model with magpylib (development-only dependency).

Two checks, each by a method sharing no code with :mod:`components.magnetics.fe_model`
or :mod:`components.magnetics.loads`:

1. **Air cores, end to end** (:func:`air_core_loads`): with ``mu_r = 1`` the coil field
   is given exactly by Biot-Savart. The windings are ``n_radial x n_axial`` coaxial
   circular loops (magpylib ``Circle``, closed-form field) carrying
   ``N I / (n_radial n_axial)`` each; the loads on the magnets (magpylib ``Cylinder``
   targets, polarisation ``Br`` along e(theta)) come from ``magpylib.getFT`` (dipole
   meshing of the target and a finite-difference field gradient, not the surface-charge
   form). This checks the FE formulation, boundary condition, current-density set-up,
   mesh, load integration and every sign convention, against an exact field.
2. **Soft iron** (:func:`iron_core_field`): the field of one powered iron-cored coil at
   the workspace centre W by the method of moments of ``magpylib-material-response``
   (``apply_demag``, susceptibility ``mu_r - 1``, Newell cell averaging). The core is
   modelled by cuboids of equal cross-section area (a square of side ``sqrt(pi) r``),
   the cone by ``n_cone_slices`` such cuboids of equal volume to the frustum slices,
   since Newell averaging (whose induced moment rises monotonically towards the
   converged value with refinement) needs cuboid cells of one orientation. The
   unpowered cores are left out (they change the field at W by < 0.2 %).
   This method converges slowly for a long high-permeability rod, from below.

Geometry and conventions are those of :mod:`components.geometry`; magpylib is imported
inside the functions.
"""

from __future__ import annotations

import numpy as np

from ..actuation import N_COILS
from ..geometry import (
    CapsuleGeometry,
    CoilGeometry,
    body_axis,
    coil_axes,
    coil_tip_positions,
    workspace_center,
)


def _rotation_to(axis: np.ndarray) -> object:
    """Rotation taking +z to ``axis`` (scipy ``Rotation``)."""
    from scipy.spatial.transform import Rotation

    rot, _ = Rotation.align_vectors([axis], [[0.0, 0.0, 1.0]])
    return rot


def _coil_frame(
    k: int, capsule: CapsuleGeometry, coils: CoilGeometry
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Tip centre, outward unit axis (from W through the tip) and polarity axis, 3-D."""
    tips = coil_tip_positions(capsule, coils)
    w = workspace_center(capsule, coils)
    out2 = (tips[k] - w) / np.linalg.norm(tips[k] - w)
    ax2 = coil_axes(capsule, coils)[k]
    return (
        np.array([tips[k][0], 0.0, tips[k][1]]),
        np.array([out2[0], 0.0, out2[1]]),
        np.array([ax2[0], 0.0, ax2[1]]),
    )


def winding_loops(
    k: int,
    capsule: CapsuleGeometry,
    coils: CoilGeometry,
    n_radial: int = 4,
    n_axial: int = 25,
) -> list[object]:
    """Circular current loops filling the winding window of coil ``k`` (0-based) at 1 A."""
    import magpylib as magpy

    tip, out, ax = _coil_frame(k, capsule, coils)
    base = tip + coils.cone_height * out
    r_in = coils.bobbin_inner_diameter / 2
    r_out = coils.bobbin_outer_diameter / 2
    radii = r_in + (np.arange(n_radial) + 0.5) * (r_out - r_in) / n_radial
    zs = (np.arange(n_axial) + 0.5) * coils.bobbin_length / n_axial
    rot = _rotation_to(ax)
    current = coils.turns / (n_radial * n_axial)
    return [
        magpy.current.Circle(
            current=current, diameter=2 * r, position=base + z * out, orientation=rot
        )
        for z in zs
        for r in radii
    ]


def _magnet_targets(capsule: CapsuleGeometry, theta_rad: np.ndarray) -> list[object]:
    import magpylib as magpy

    mag = capsule.magnet
    targets: list[object] = []
    for th in theta_rad:
        e2 = body_axis(float(th))
        e3 = np.array([e2[0], 0.0, e2[1]])
        rot = _rotation_to(e3)
        for s in capsule.magnet_axial_positions:
            targets.append(
                magpy.magnet.Cylinder(
                    polarization=(0.0, 0.0, mag.remanence),
                    dimension=(mag.diameter, mag.length),
                    position=s * e3,
                    orientation=rot,
                )
            )
    return targets


def air_core_loads(
    theta_rad: np.ndarray,
    capsule: CapsuleGeometry | None = None,
    coils: CoilGeometry | None = None,
    target_meshing: int = 200,
) -> dict[str, np.ndarray]:
    """Per-ampere loads on the magnets from the windings alone (no iron), by magpylib.

    Parameters
    ----------
    theta_rad : ndarray, shape (n,)
        Pitch angles, rad.
    capsule, coils : geometry dataclasses
        Defaults: the paper's values (the core permeability is not used).
    target_meshing : int
        Cells of each magnet in ``getFT``.

    Returns
    -------
    dict
        ``force`` (n, 4, 2, 3) N/A, ``pitch_torque`` (n, 4, 2) N m/A (direct torque about
        the magnet centre as a pitch moment), ``tau`` (n, 4) N m/A about P,
        ``field_at_center`` (4, 3) T/A.
    """
    import magpylib as magpy

    capsule = capsule or CapsuleGeometry()
    coils = coils or CoilGeometry()
    theta_rad = np.asarray(theta_rad, dtype=float)
    n = theta_rad.shape[0]
    targets = _magnet_targets(capsule, theta_rad)
    w = workspace_center(capsule, coils)
    force = np.empty((n, N_COILS, 2, 3))
    torque = np.empty((n, N_COILS, 2, 3))
    b_w = np.empty((N_COILS, 3))
    for k in range(N_COILS):
        coil = magpy.Collection(*winding_loops(k, capsule, coils))
        b_w[k] = magpy.getB(coil, np.array([w[0], 0.0, w[1]]))
        f, t = magpy.getFT(coil, targets, meshing=target_meshing, eps=1e-5 * 0.05)
        force[:, k] = np.asarray(f).reshape(n, 2, 3)
        torque[:, k] = np.asarray(t).reshape(n, 2, 3)
    pitch = -torque[..., 1]
    s = np.asarray(capsule.magnet_axial_positions)
    rx = s[None, :] * np.cos(theta_rad)[:, None]
    rz = s[None, :] * np.sin(theta_rad)[:, None]
    tau = (pitch + rx[:, None, :] * force[..., 2] - rz[:, None, :] * force[..., 0]).sum(axis=2)
    return {"force": force, "pitch_torque": pitch, "tau": tau, "field_at_center": b_w}


def iron_core_field(
    k: int = 0,
    capsule: CapsuleGeometry | None = None,
    coils: CoilGeometry | None = None,
    n_cone_slices: int = 6,
    cells_across: int = 2,
    points: np.ndarray | None = None,
) -> np.ndarray:
    """Per-ampere field of iron-cored coil ``k`` (0-based) by the method of moments.

    Parameters
    ----------
    k : int
        Coil index, 0..3.
    capsule, coils : geometry dataclasses
        Defaults: the paper's values.
    n_cone_slices : int
        Cuboids approximating the cone.
    cells_across : int
        Cells across the thinnest iron part (``mesh_uniform``).
    points : ndarray, shape (m, 3), optional
        Where to evaluate, m (default: the workspace centre W).

    Returns
    -------
    ndarray, shape (m, 3)
        Flux density per ampere, T/A.
    """
    import magpylib as magpy
    from magpylib_material_response.demag import apply_demag
    from magpylib_material_response.meshing import mesh_uniform

    capsule = capsule or CapsuleGeometry()
    coils = coils or CoilGeometry()
    tip, out, _ = _coil_frame(k, capsule, coils)
    rot = _rotation_to(out)
    sq = np.sqrt(np.pi)  # side of the square of equal area to a disc of unit radius
    r_in = coils.bobbin_inner_diameter / 2
    base = tip + coils.cone_height * out
    iron = [
        magpy.magnet.Cuboid(
            polarization=(0.0, 0.0, 0.0),
            dimension=(sq * r_in, sq * r_in, coils.bobbin_length),
            position=base + 0.5 * coils.bobbin_length * out,
            orientation=rot,
        )
    ]
    rb = coils.cone_base_diameter / 2
    rt = coils.cone_tip_diameter / 2
    hs = coils.cone_height / n_cone_slices
    for i in range(n_cone_slices):
        ra = rt + (rb - rt) * i / n_cone_slices
        rc = rt + (rb - rt) * (i + 1) / n_cone_slices
        r_eq = float(np.sqrt((ra**2 + ra * rc + rc**2) / 3))  # equal frustum volume
        iron.append(
            magpy.magnet.Cuboid(
                polarization=(0.0, 0.0, 0.0),
                dimension=(sq * r_eq, sq * r_eq, hs),
                position=tip + (i + 0.5) * hs * out,
                orientation=rot,
            )
        )
    core = magpy.Collection(*iron)
    setattr(core, "susceptibility", coils.core_relative_permeability - 1.0)  # noqa: B010
    cells = mesh_uniform(core, cells_across=cells_across)
    model = magpy.Collection(magpy.Collection(*winding_loops(k, capsule, coils)), cells)
    solved = apply_demag(model, interaction="newell")
    if points is None:
        w = workspace_center(capsule, coils)
        points = np.array([[w[0], 0.0, w[1]]])
    return np.asarray(magpy.getB(solved, points)).reshape(-1, 3)
