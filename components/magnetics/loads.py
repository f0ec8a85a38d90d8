"""Force and torque on the capsule magnets in a given external field (pure numpy).

A uniformly magnetised cylinder (magnetisation ``M = Br / mu0`` along the body axis
``e(theta)``) in an external field ``B`` that is curl- and divergence-free over its
volume (no sources there) is equivalent to two sheets of magnetic surface charge
``sigma = M . n`` on its end faces (``+M`` on the face towards ``+e``, ``-M`` on the other;
zero on the mantle, no volume charge). Hence, with ``r_c`` the magnet centre,

* force ``F = M (integral_top B dA - integral_bottom B dA)``,
* torque about the centre ``T = M (integral_top (r - r_c) x B dA - integral_bottom ...)``,

which contains both the ``m x B`` alignment torque and the moment of the distributed
gradient force about the centre. Only ``B`` is needed (no field derivative), which
suits a finite-element field whose derivative is one order less accurate.

The faces are integrated by a tensor Gauss rule: Gauss-Legendre in the radius
(weight ``r dr``) times the uniform (trapezoidal, spectrally accurate) rule in the
azimuth.

Frames: 3-D world ``(X, Y, Z)``, pitch plane ``Y = 0``. A pitch moment is positive
when it increases theta (from +X towards +Z), i.e. it is ``-T_Y`` of the right-handed
3-D torque; in 2-D terms ``a x b = a_x b_z - a_z b_x`` (see :mod:`components.actuation`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..geometry import MU0, CapsuleGeometry, body_axis

#: A field evaluator: points, shape (n, 3) in m -> flux density per ampere of each of the
#: ``n_src`` excitations, shape (n_src, n, 3) in T/A.
FieldFunction = Callable[[np.ndarray], np.ndarray]


@dataclass(frozen=True)
class FaceQuadrature:
    """Points and weights for the two end faces of one magnet.

    Attributes
    ----------
    points : ndarray, shape (2, q, 3)
        World points, m; index 0 the face towards +e (charge +M), 1 the other face.
    offsets : ndarray, shape (2, q, 3)
        ``points - r_c``, m.
    weights : ndarray, shape (q,)
        Area weights, m^2 (sum = face area).
    """

    points: np.ndarray
    offsets: np.ndarray
    weights: np.ndarray


def face_quadrature(
    center: np.ndarray, axis: np.ndarray, radius: float, length: float, n_r: int, n_phi: int
) -> FaceQuadrature:
    """Quadrature on the two end faces of a cylinder.

    Parameters
    ----------
    center : ndarray, shape (3,)
        Cylinder centre, m.
    axis : ndarray, shape (3,)
        Unit axis (magnetisation direction).
    radius, length : float
        Cylinder radius and length, m.
    n_r, n_phi : int
        Radial Gauss points and azimuthal points.

    Returns
    -------
    FaceQuadrature
    """
    axis = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    helper = np.array([0.0, 1.0, 0.0]) if abs(axis[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
    u1 = np.cross(helper, axis)
    u1 /= np.linalg.norm(u1)
    u2 = np.cross(axis, u1)
    x, w = np.polynomial.legendre.leggauss(n_r)
    r = 0.5 * radius * (x + 1.0)
    wr = 0.5 * radius * w * r
    phi = 2 * np.pi * np.arange(n_phi) / n_phi
    rr, pp = np.meshgrid(r, phi, indexing="ij")
    weights = (wr[:, None] * np.full(n_phi, 2 * np.pi / n_phi)[None, :]).ravel()
    disc = rr.ravel()[:, None] * (
        np.cos(pp.ravel())[:, None] * u1[None, :] + np.sin(pp.ravel())[:, None] * u2[None, :]
    )
    offsets = np.stack([disc + 0.5 * length * axis, disc - 0.5 * length * axis])
    return FaceQuadrature(np.asarray(center)[None, None, :] + offsets, offsets, weights)


@dataclass(frozen=True)
class MagnetLoads:
    """Per-ampere loads on each magnet over the pitch grid, per excitation.

    Attributes
    ----------
    theta_rad : ndarray, shape (n,)
        Pitch grid, rad.
    force : ndarray, shape (n, n_src, 2, 3)
        3-D force ``(F_X, F_Y, F_Z)`` on magnet j per ampere of excitation k, N/A.
    torque : ndarray, shape (n, n_src, 2, 3)
        3-D torque about the magnet centre, N m/A (right-handed).
    pitch_torque : ndarray, shape (n, n_src, 2)
        Direct torque as a pitch moment, ``-torque[..., 1]``, N m/A.
    tau : ndarray, shape (n, n_src)
        Total pitch moment about the contact point P,
        ``sum_j pitch_torque_j + r_jx F_jz - r_jz F_jx``, N m/A.
    """

    theta_rad: np.ndarray
    force: np.ndarray
    torque: np.ndarray
    pitch_torque: np.ndarray
    tau: np.ndarray


def magnet_loads(
    field: FieldFunction,
    capsule: CapsuleGeometry,
    theta_rad: np.ndarray,
    n_src: int,
    n_r: int = 6,
    n_phi: int = 16,
) -> MagnetLoads:
    """Integrate the surface-charge form of force and torque over both magnets.

    Parameters
    ----------
    field : FieldFunction
        External flux density per ampere, T/A (without the magnets' own field).
    capsule : CapsuleGeometry
        Magnet size, remanence and axial positions ``s_1, s_2`` from the pivot P.
    theta_rad : ndarray, shape (n,)
        Pitch angles, rad.
    n_src : int
        Number of excitations ``field`` returns.
    n_r, n_phi : int
        Face quadrature order (radial Gauss points, azimuthal points).

    Returns
    -------
    MagnetLoads
    """
    theta_rad = np.asarray(theta_rad, dtype=float)
    mag = capsule.magnet
    m_density = mag.remanence / MU0
    n = theta_rad.shape[0]
    quads = []
    for th in theta_rad:
        e2 = body_axis(float(th))
        e3 = np.array([e2[0], 0.0, e2[1]])
        for s in capsule.magnet_axial_positions:
            quads.append(face_quadrature(s * e3, e3, mag.diameter / 2, mag.length, n_r, n_phi))
    q = quads[0].weights.shape[0]
    pts = np.concatenate([fq.points.reshape(-1, 3) for fq in quads])
    b = field(pts).reshape(n_src, n, 2, 2, q, 3)  # src, theta, magnet, face, point, xyz
    w = quads[0].weights
    sign = np.array([1.0, -1.0])
    force = m_density * np.einsum("ktjfpc,f,p->tkjc", b, sign, w)
    offs = np.stack([fq.offsets for fq in quads]).reshape(n, 2, 2, q, 3)
    rxb = np.cross(offs[None], b)
    torque = m_density * np.einsum("ktjfpc,f,p->tkjc", rxb, sign, w)
    pitch = -torque[..., 1]
    s_arr = np.asarray(capsule.magnet_axial_positions)
    rx = s_arr[None, :] * np.cos(theta_rad)[:, None]  # (n, 2)
    rz = s_arr[None, :] * np.sin(theta_rad)[:, None]
    moment_f = rx[:, None, :] * force[..., 2] - rz[:, None, :] * force[..., 0]
    tau = (pitch + moment_f).sum(axis=2)
    return MagnetLoads(theta_rad, force, torque, pitch, tau)
