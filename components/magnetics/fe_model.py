"""3-D magnetostatic finite-element model of the four-coil array (NGSolve).

What is solved
--------------
The magnetic vector potential ``A`` (``B = curl A``) in a large air box holding the
four coil-core assemblies of the paper (section II-B):

* soft-iron core: a cylinder of the bobbin's inner diameter (20 mm) and length (100 mm,
  *assumed*: the core fills the bobbin) ending in a cone (base 20 mm, tip 10 mm, height
  57 mm) whose tip centre is the coil's tip position; linear iron,
  ``mu_r = CoilGeometry.core_relative_permeability`` (far below saturation at 1 A);
* winding: the bobbin window (ID 20, OD 38, length 100 mm) coaxial with the core and
  behind the cone base, as a region of uniform azimuthal current density
  ``J = N I / (window area)`` (the 1500 turns smeared out; *assumed*: no bobbin wall);
* air box: a cube of side ``2 * air_half`` centred on the workspace centre W; on its
  faces the natural boundary condition of the A-formulation, ``n x H = 0`` (zero
  tangential H, as in the paper's Maxwell model);
* a refinement box enclosing every position the magnets take over 0..90 deg, meshed
  with ``fine_h`` (the paper: 1 mm in a 20 mm box around the magnet).

The geometry (coil tip positions, axes, polarity) is that of
:mod:`components.geometry`: tips on the corners of a 75.2 mm square in the pitch plane
X-Z centred on W, each core axis through W, the axes in the plane ``Y = 0``. Positive
current magnetises a core along its axis direction with positive Z component.

Weak form: ``(nu curl A, curl v) + eps (A, v) = (J, v)`` for all ``v`` in a
high-order Nedelec space without gradient functions (``nograds``); the small
``eps = 1e-6 nu0 / ell^2`` (``ell`` = 0.1 m, a field length scale) regularises the
gauge freedom (relative effect ~1e-6). It is solved by CG with a BDDC preconditioner.

Pose independence
-----------------
The magnets are not in the mesh. With linear iron the field is a superposition of a
current-driven part (linear in the coil currents) and the field the magnets induce in
the iron (independent of the currents). The per-ampere tables need only the former, so
one system matrix serves the four coils (four right-hand sides, one preconditioner)
and any pose of the capsule. The current-independent pull of the magnets on the iron
(about 1 % of ``m g L``) and the magnets' mutual force (internal to the
rigid capsule, paper section II-D) are not in the table. The loads on the magnets are
integrated from ``B`` by :func:`components.magnetics.loads.magnet_loads`.

NGSolve is imported inside the functions, so this module imports without it.
"""

from __future__ import annotations

import datetime as _dt
import importlib.metadata
import math
import os
import re
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from ..actuation import N_COILS, ActuationTable
from ..geometry import (
    MU0,
    CapsuleGeometry,
    CoilGeometry,
    coil_axes,
    coil_tip_positions,
    workspace_center,
)
from ..magnetics.loads import MagnetLoads, magnet_loads


def fea_requirements() -> list[str]:
    """The requirements of the package's ``fea`` extra, as installed (its metadata, from
    ``pyproject.toml``), for the hint when NGSolve is missing: an installed wheel has no
    ``.[fea]`` to install. Empty where the package's metadata is not installed."""
    try:
        requires = importlib.metadata.requires("capsule-cosim") or []
    except importlib.metadata.PackageNotFoundError:
        return []
    return [r.split(";")[0].strip() for r in requires if re.search(r"extra\s*==\s*.fea.", r)]


class SolverMissingError(RuntimeError):
    """NGSolve (the optional ``fea`` extra) is not installed."""


class SolverFailedError(RuntimeError):
    """A CG solve stopped short of its tolerance: its field is not the FE solution."""


CG_MAX_ITERATIONS = 2000
"""Iterations a coil's CG solve may take (BDDC needs tens on the paper's meshes)."""


def require_converged(residuals: Sequence[float], tol: float, what: str) -> None:
    """Refuse a CG solve whose last residual is not within ``tol`` of its first.

    NGSolve's ``CGSolver`` stops at its iteration limit (or on a breakdown) without
    a word when it does not print its rates, and leaves its last iterate in the
    solution vector: a table computed from it would look like any other.

    Parameters
    ----------
    residuals : sequence of float
        The solver's preconditioned residual norms, first to last (``solver.residuals``).
    tol : float
        Relative residual the solve was asked for.
    what : str
        The solve, for the message (e.g. ``'coil 2'``).

    Raises
    ------
    SolverFailedError
        The last residual exceeds ``tol`` times the first, or is not a number.
    """
    if not residuals or residuals[0] == 0.0:
        return  # a zero right-hand side: the zero field is exact
    ratio = residuals[-1] / residuals[0]
    if ratio <= tol:
        return
    raise SolverFailedError(
        f"FE solve of {what}: CG stopped after {len(residuals)} iterations at relative "
        f"residual {ratio:.3g}, above its tolerance {tol:g}"
    )


@dataclass(frozen=True)
class MeshSettings:
    """Mesh and discretisation parameters.

    Parameters
    ----------
    fine_h : float
        Maximum element size in the refinement box around the magnet sweep, m.
    iron_h : float
        Maximum element size in the cores, m.
    coil_h : float
        Maximum element size in the windings, m.
    air_h : float
        Maximum element size in the outer air, m.
    air_half : float
        Half side of the air box, m (about 3x the array's extent).
    order : int
        Polynomial order of the Nedelec space (B is of order ``order - 1``).
    curvature_order : int
        Order of the curved-element geometry approximation.
    """

    fine_h: float = 1.5e-3
    iron_h: float = 4e-3
    coil_h: float = 6e-3
    air_h: float = 60e-3
    air_half: float = 0.6
    order: int = 2
    curvature_order: int = 2


#: Quick model for the test suite (well under a minute on two cores).
COARSE = MeshSettings(fine_h=4e-3, iron_h=6e-3, coil_h=10e-3, air_h=100e-3, order=2)
#: Default model for the committed table.
FULL = MeshSettings()

#: Pitch step of the paper's grid, deg.
PAPER_STEP_DEG = 5.0
#: Pitch grid of the paper, 0..90 deg in PAPER_STEP_DEG steps, rad.
PAPER_GRID = np.radians(np.arange(0.0, 90.0 + 1e-9, PAPER_STEP_DEG))


@dataclass
class FieldSolution:
    """Per-ampere coil fields from one FE model.

    Attributes
    ----------
    evaluate : callable
        ``points (n, 3) m -> B (4, n, 3) T/A``, the flux density per ampere of each coil.
    info : dict
        Solver name and version, mesh size, number of elements, DOFs, times, iterations.
    """

    evaluate: Callable[[np.ndarray], np.ndarray]
    info: dict[str, str] = field(default_factory=dict)

    def __call__(self, points: np.ndarray) -> np.ndarray:
        """Flux density per ampere of each coil at ``points`` (shape (n, 3), m), T/A."""
        return self.evaluate(points)


def _import_ngsolve() -> tuple[Any, Any]:
    try:
        import ngsolve
        from netgen import occ
    except ImportError as exc:  # pragma: no cover - depends on the environment
        named = " ".join(f"'{r}'" for r in fea_requirements()) or "'ngsolve'"
        raise SolverMissingError(
            f"the FE solver NGSolve is not installed; install it with: pip install {named} "
            "(from a checkout: pip install -e '.[fea]')"
        ) from exc
    return ngsolve, occ


def _to3(v: np.ndarray) -> tuple[float, float, float]:
    return (float(v[0]), 0.0, float(v[1]))


def build_geometry(capsule: CapsuleGeometry, coils: CoilGeometry, settings: MeshSettings) -> Any:
    """OCC geometry of the air box, refinement box, cores and windings.

    Materials: ``air``, ``fine`` (refinement box, air), ``core1..4``, ``coil1..4``.

    Returns
    -------
    netgen.occ.OCCGeometry
    """
    _, occ = _import_ngsolve()
    tips = coil_tip_positions(capsule, coils)
    w = workspace_center(capsule, coils)
    parts = []
    r_core = coils.bobbin_inner_diameter / 2
    for k in range(N_COILS):
        out = (tips[k] - w) / np.linalg.norm(tips[k] - w)  # from W out through the tip
        base = tips[k] + coils.cone_height * out
        cone = occ.Cone(
            occ.gp_Ax2(occ.Pnt(*_to3(base)), occ.gp_Dir(*_to3(-out))),
            coils.cone_base_diameter / 2,
            coils.cone_tip_diameter / 2,
            coils.cone_height,
            2 * math.pi,
        )
        axis = occ.gp_Ax2(occ.Pnt(*_to3(base)), occ.gp_Dir(*_to3(out)))
        rod = occ.Cylinder(axis, r_core, coils.bobbin_length)
        core = cone + rod
        core.mat(f"core{k + 1}")
        core.maxh = settings.iron_h
        outer = occ.Cylinder(axis, coils.bobbin_outer_diameter / 2, coils.bobbin_length)
        winding = outer - occ.Cylinder(axis, r_core, coils.bobbin_length)
        winding.mat(f"coil{k + 1}")
        winding.maxh = settings.coil_h
        parts += [core, winding]
    # refinement box: every magnet position over 0..90 deg, with a margin
    s_out = capsule.magnet_axial_positions[1] + capsule.magnet.length / 2
    margin = capsule.magnet.diameter / 2 + 2 * settings.fine_h
    fine = occ.Box(
        occ.Pnt(-margin, -margin, -margin), occ.Pnt(s_out + margin, margin, s_out + margin)
    )
    fine.mat("fine")
    fine.maxh = settings.fine_h
    c = _to3(w)
    a = settings.air_half
    air = occ.Box(occ.Pnt(c[0] - a, -a, c[2] - a), occ.Pnt(c[0] + a, a, c[2] + a))
    air = air - fine
    for p in parts:
        air = air - p
    air.mat("air")
    air.maxh = settings.air_h
    return occ.OCCGeometry(occ.Glue([air, fine, *parts]))


def solve_coil_fields(
    capsule: CapsuleGeometry | None = None,
    coils: CoilGeometry | None = None,
    settings: MeshSettings = FULL,
    threads: int | None = None,
    tol: float = 1e-9,
) -> FieldSolution:
    """Mesh the array and solve one magnetostatic problem per coil at 1 A.

    Parameters
    ----------
    capsule, coils : geometry dataclasses
        Defaults: the paper's values.
    settings : MeshSettings
        Mesh sizes and order (:data:`COARSE` or :data:`FULL`).
    threads : int, optional
        Worker threads (default: the number of CPUs, at most 8).
    tol : float
        Relative residual of the CG solves.

    Returns
    -------
    FieldSolution
        ``B`` per ampere of each coil, T/A, and solver information.

    Raises
    ------
    SolverMissingError
        NGSolve is not installed.
    SolverFailedError
        A coil's CG solve did not reach ``tol`` (:func:`require_converged`).
    """
    ngsolve, _ = _import_ngsolve()
    ng = ngsolve
    capsule = capsule or CapsuleGeometry()
    coils = coils or CoilGeometry()
    n_threads = threads or min(os.cpu_count() or 1, 8)
    ng.SetNumThreads(n_threads)
    t0 = time.perf_counter()
    geo = build_geometry(capsule, coils, settings)
    ngmesh = geo.GenerateMesh(maxh=settings.air_h)
    mesh = ng.Mesh(ngmesh)
    mesh.Curve(settings.curvature_order)
    t_mesh = time.perf_counter() - t0

    nu0 = 1 / MU0
    mu_r = coils.core_relative_permeability
    nu_vals = {f"core{k + 1}": nu0 / mu_r for k in range(N_COILS)}
    nu = mesh.MaterialCF(nu_vals, default=nu0)
    eps = 1e-6 * nu0 / 0.1**2

    tips = coil_tip_positions(capsule, coils)
    w = workspace_center(capsule, coils)
    axes = coil_axes(capsule, coils)
    window = (coils.bobbin_outer_diameter - coils.bobbin_inner_diameter) / 2 * coils.bobbin_length
    j0 = coils.turns / window  # A/m^2 per ampere

    with ng.TaskManager():
        fes = ng.HCurl(mesh, order=settings.order, nograds=True)
        u, v = fes.TnT()
        a_form = ng.BilinearForm(fes)
        a_form += nu * ng.curl(u) * ng.curl(v) * ng.dx + eps * u * v * ng.dx
        pre = ng.Preconditioner(a_form, "bddc")
        t1 = time.perf_counter()
        a_form.Assemble()
        t_asm = time.perf_counter() - t1
        gfs = []
        iters = []
        t2 = time.perf_counter()
        for k in range(N_COILS):
            out = (tips[k] - w) / np.linalg.norm(tips[k] - w)
            c0 = tips[k] + coils.cone_height * out
            ax = np.array(_to3(axes[k]))
            d = ng.CF((ng.x - c0[0], ng.y, ng.z - c0[1]))
            ax_cf = ng.CF(tuple(float(a) for a in ax))
            d_perp = d - (d * ax_cf) * ax_cf
            phi = ng.Cross(ax_cf, d_perp) / ng.Norm(d_perp)
            jcf = mesh.MaterialCF({f"coil{k + 1}": j0 * phi}, default=ng.CF((0, 0, 0)))
            f = ng.LinearForm(jcf * v * ng.dx(bonus_intorder=2)).Assemble()
            gf = ng.GridFunction(fes)
            solver = ng.solvers.CGSolver(
                mat=a_form.mat, pre=pre.mat, tol=tol, maxiter=CG_MAX_ITERATIONS, printrates=False
            )
            gf.vec.data = solver * f.vec
            require_converged(solver.residuals, tol, f"coil {k + 1}")
            iters.append(solver.iterations)
            gfs.append(gf)
        t_solve = time.perf_counter() - t2

    bfields = [ng.curl(gf) for gf in gfs]

    def evaluate(points: np.ndarray) -> np.ndarray:
        pts = np.asarray(points, dtype=float).reshape(-1, 3)
        mips = mesh(pts[:, 0], pts[:, 1], pts[:, 2])
        return np.stack([np.asarray(b(mips)).reshape(-1, 3) for b in bfields])

    info = {
        "solver": f"NGSolve {ng.__version__} (netgen OCC geometry; A-formulation, "
        f"HCurl order {settings.order} nograds, eps-regularised; CG + BDDC, tol {tol:g})",
        "mesh": (
            f"fine_h {settings.fine_h * 1e3:g} mm (magnet sweep box), iron_h "
            f"{settings.iron_h * 1e3:g} mm, coil_h {settings.coil_h * 1e3:g} mm, air_h "
            f"{settings.air_h * 1e3:g} mm, air box half side {settings.air_half:g} m, "
            f"curved order {settings.curvature_order}; {mesh.ne} tetrahedra"
        ),
        "dofs": str(fes.ndof),
        "cg_iterations": " ".join(str(i) for i in iters),
        "threads": str(n_threads),
        "time_mesh_s": f"{t_mesh:.1f}",
        "time_assemble_s": f"{t_asm:.1f}",
        "time_solve_s": f"{t_solve:.1f}",
    }
    return FieldSolution(evaluate, info)


@dataclass(frozen=True)
class GenerationResult:
    """A generated table with its diagnostics.

    Attributes
    ----------
    table : ActuationTable
        Per-coil per-ampere table (what the plant loads).
    loads : MagnetLoads
        Full 3-D loads (including ``F_Y``), per coil.
    field_at_center : ndarray, shape (4, 3)
        Per-ampere flux density of each coil at W, T/A.
    solution : FieldSolution
        The solved fields (evaluate ``B`` anywhere in the mesh).
    """

    table: ActuationTable
    loads: MagnetLoads
    field_at_center: np.ndarray
    solution: FieldSolution

    def vertical_field_angle_deg(self) -> float:
        """Direction of ``B`` at W with all four coils at +1 A, deg from +X in the X-Z plane."""
        b = self.field_at_center.sum(axis=0)
        return math.degrees(math.atan2(b[2], b[0]))

    def fy_ratio_vertical(self) -> float:
        """max |F_Y| / max(|F_X|, |F_Z|) over the grid and both magnets, all four coils."""
        f = self.loads.force.sum(axis=1)  # (n, 2, 3)
        return float(np.abs(f[..., 1]).max() / np.abs(f[..., [0, 2]]).max())


def loads_to_table(
    loads: MagnetLoads, provenance: dict[str, str], n_coils: int = N_COILS
) -> ActuationTable:
    """Pack per-coil loads into an :class:`ActuationTable`."""
    if loads.force.shape[1] != n_coils:
        raise ValueError(f"expected loads for {n_coils} coils, got {loads.force.shape[1]}")
    return ActuationTable(
        theta_rad=loads.theta_rad.copy(),
        force_x=loads.force[..., 0].copy(),
        force_z=loads.force[..., 2].copy(),
        torque_y=loads.pitch_torque.copy(),
        tau=loads.tau.copy(),
        provenance=provenance,
    )


def geometry_provenance(capsule: CapsuleGeometry, coils: CoilGeometry) -> dict[str, str]:
    """Provenance entries describing the geometry and the standing assumptions."""
    return {
        "geometry_capsule": repr(asdict(capsule)),
        "geometry_coils": repr(asdict(coils)),
        "assumptions": (
            "pitch plane X-Z with pivot P at the origin (rear end face centre); cone tips on "
            "the corners of a square of side square_side centred on W = L e(pi/4), core "
            "axes through W in the plane Y=0; core = cylinder of bobbin ID and length plus "
            "cone; winding fills the bobbin window with uniform azimuthal current density; "
            "linear iron; magnets uniformly magnetised Br/mu0 along e(theta) and absent from "
            "the mesh (per-ampere loads only: current-independent magnet-iron pull and "
            "magnet-magnet force excluded); loads by the surface-charge form on the end "
            "faces; Ty = direct torque about the magnet centre as a pitch moment (positive "
            "increases theta); tau = sum_j Ty_j + r_jx F_jz - r_jz F_jx about P"
        ),
        "date": _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
    }


def generate_table(
    capsule: CapsuleGeometry | None = None,
    coils: CoilGeometry | None = None,
    settings: MeshSettings = FULL,
    theta_rad: np.ndarray = PAPER_GRID,
    threads: int | None = None,
    label: str = "full",
) -> GenerationResult:
    """Solve the FE model and integrate the loads on the magnets over the pitch grid.

    Parameters
    ----------
    capsule, coils : geometry dataclasses
        Defaults: the paper's values.
    settings : MeshSettings
        :data:`FULL` (committed table) or :data:`COARSE` (tests).
    theta_rad : ndarray
        Pitch grid, rad (default 0..90 deg in 5 deg steps).
    threads : int, optional
        Worker threads.
    label : str
        Name of the mesh variant, recorded in the provenance.

    Returns
    -------
    GenerationResult
    """
    capsule = capsule or CapsuleGeometry()
    coils = coils or CoilGeometry()
    t0 = time.perf_counter()
    sol = solve_coil_fields(capsule, coils, settings, threads)
    t1 = time.perf_counter()
    loads = magnet_loads(sol, capsule, theta_rad, N_COILS)
    w = workspace_center(capsule, coils)
    b_w = sol(np.array([[w[0], 0.0, w[1]]]))[:, 0, :]
    t_total = time.perf_counter() - t0
    prov: dict[str, str] = {"source": f"finite-element model ({label} mesh)"}
    prov.update(sol.info)
    prov["time_loads_s"] = f"{time.perf_counter() - t1:.1f}"
    prov["wall_time_s"] = f"{t_total:.1f}"
    prov.update(geometry_provenance(capsule, coils))
    result = GenerationResult(loads_to_table(loads, prov), loads, b_w, sol)
    prov["field_at_W_all_four_deg"] = f"{result.vertical_field_angle_deg():.2f}"
    prov["field_at_W_per_A_mT"] = " ".join(
        f"coil{k + 1}=({b_w[k, 0] * 1e3:.4f},{b_w[k, 1] * 1e3:.4f},{b_w[k, 2] * 1e3:.4f})"
        for k in range(N_COILS)
    )
    prov["fy_ratio_vertical"] = f"{result.fy_ratio_vertical():.2e}"
    return result
