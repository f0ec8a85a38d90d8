"""Magnetic actuation lookup table (FEA-LUT) and its interpolation.

The table holds, per ampere of each coil k = 1..4 alone and for each magnet j = 1, 2,
over the pitch grid ``theta_j`` (paper, section II-D and III-A):

* ``F_x``, ``F_z``: force on the magnet in the world frame, N/A;
* ``T_y``: direct magnetic torque on the magnet about the pitch axis, N m/A;
* ``tau``: total pitch moment about the contact point per ampere of coil k,
  ``tau_k = sum_j T_y,j + (r_j x F_j)_y`` with ``(r x F)_y = r_x F_z - r_z F_x``, N m/A.

Sign convention: a moment is positive when it increases theta (counter-clockwise from
+X towards +Z, see :mod:`components.geometry`). The soft iron is linear (far below
saturation at 1 A), so per-coil tables superpose:
``tau_mag(theta, i) = alpha * sum_k i_k tau_k(theta)`` (paper, eq. for tau_FE).

CSV format: ``# key: value`` provenance lines first, then one header row of named
columns in SI units, one row per grid angle, ``theta_rad`` first and strictly
increasing.

Interpolation: a C2 cubic spline (scipy ``CubicSpline``, not-a-knot) per coil. C2
continuity keeps the MPC's and the linear analysis' Jacobian ``d tau / d theta``
continuous across grid nodes (linear interpolation would make it jump, PCHIP is only
C1). Outside the table's range the angle is clamped to the end of the grid with a
``RuntimeWarning`` (issued once per map); there is no silent extrapolation.
"""

from __future__ import annotations

import csv
import io
import math
import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.interpolate import CubicSpline

N_COILS = 4
N_MAGNETS = 2
DEFAULT_TABLE_PATH = Path(__file__).with_name("data") / "actuation_table.csv"

MAGNET_QUANTITIES = (("Fx", "N_per_A"), ("Fz", "N_per_A"), ("Ty", "Nm_per_A"))


def magnet_column(coil: int, magnet: int, quantity: str) -> str:
    """Column name of a per-magnet quantity ('Fx', 'Fz' or 'Ty') for coil k, magnet j."""
    unit = dict(MAGNET_QUANTITIES)[quantity]
    return f"coil{coil}_magnet{magnet}_{quantity}_{unit}"


def tau_column(coil: int) -> str:
    """Column name of the total pitch moment per ampere of coil k about the contact point."""
    return f"coil{coil}_tau_Nm_per_A"


def table_columns() -> list[str]:
    """All columns of the table, in file order."""
    cols = ["theta_rad"]
    for k in range(1, N_COILS + 1):
        for j in range(1, N_MAGNETS + 1):
            cols += [magnet_column(k, j, q) for q, _ in MAGNET_QUANTITIES]
        cols.append(tau_column(k))
    return cols


class TableError(ValueError):
    """A lookup table that cannot be used; the message names the file and what is wrong."""


@dataclass(frozen=True)
class ActuationTable:
    """Per-ampere force and torque lookup table.

    Attributes
    ----------
    theta_rad : ndarray, shape (n,)
        Pitch grid, rad, strictly increasing.
    force_x, force_z, torque_y : ndarray, shape (n, 4, 2)
        Per-ampere force (N/A) and direct torque (N m/A) on magnet j from coil k.
    tau : ndarray, shape (n, 4)
        Total pitch moment about the contact point per ampere of coil k, N m/A.
    provenance : Mapping[str, str]
        Solver, version, mesh, DOFs, wall time, geometry, assumptions, date.
    """

    theta_rad: np.ndarray
    force_x: np.ndarray
    force_z: np.ndarray
    torque_y: np.ndarray
    tau: np.ndarray
    provenance: Mapping[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = self.theta_rad.shape[0]
        if self.theta_rad.ndim != 1 or n < 4:
            raise TableError("actuation table needs a 1-D pitch grid of at least 4 angles")
        for name, shape in (
            ("force_x", (n, N_COILS, N_MAGNETS)),
            ("force_z", (n, N_COILS, N_MAGNETS)),
            ("torque_y", (n, N_COILS, N_MAGNETS)),
            ("tau", (n, N_COILS)),
        ):
            arr = getattr(self, name)
            if arr.shape != shape:
                raise TableError(f"actuation table {name} has shape {arr.shape}, expected {shape}")
            if not np.all(np.isfinite(arr)):
                raise TableError(f"actuation table {name} holds NaN or infinite values")
        if not np.all(np.isfinite(self.theta_rad)) or np.any(np.diff(self.theta_rad) <= 0):
            raise TableError("actuation table theta_rad must be finite and strictly increasing")

    def pattern_tau(self, currents: tuple[float, float, float, float]) -> np.ndarray:
        """Pitch moment for fixed coil currents (A) at the grid angles, N m, shape (n,)."""
        return self.tau @ np.asarray(currents, dtype=float)

    def to_csv(self, path: str | Path) -> None:
        """Write the table with its provenance block."""
        buf = io.StringIO()
        for key, value in self.provenance.items():
            text = " ".join(str(value).split())
            buf.write(f"# {key}: {text}\n")
        writer = csv.writer(buf, lineterminator="\n")
        writer.writerow(table_columns())
        for r in range(self.theta_rad.shape[0]):
            row = [self.theta_rad[r]]
            for k in range(N_COILS):
                for j in range(N_MAGNETS):
                    row += [self.force_x[r, k, j], self.force_z[r, k, j], self.torque_y[r, k, j]]
                row.append(self.tau[r, k])
            writer.writerow([repr(float(v)) for v in row])
        Path(path).write_text(buf.getvalue())

    @classmethod
    def from_csv(cls, path: str | Path) -> ActuationTable:
        """Read a table written by :meth:`to_csv`; a bad file raises :class:`TableError`."""
        path = Path(path)
        try:
            text = path.read_text()
        except OSError as exc:
            raise TableError(f"{path}: cannot read actuation table ({exc.strerror})") from exc
        provenance: dict[str, str] = {}
        body: list[str] = []
        numbers: list[int] = []  # the file line of each body line, for the messages
        for number, line in enumerate(text.splitlines(), start=1):
            if line.startswith("#"):
                key, _, value = line[1:].partition(":")
                provenance[key.strip()] = value.strip()
            elif line.strip():
                body.append(line)
                numbers.append(number)
        rows = list(csv.reader(body))
        if not rows:
            raise TableError(f"{path}: actuation table has no header row")
        header = [h.strip() for h in rows[0]]
        missing = [c for c in table_columns() if c not in header]
        if missing:
            raise TableError(f"{path}: actuation table lacks column {missing[0]!r}")
        idx = {name: header.index(name) for name in table_columns()}
        data = np.empty((len(rows) - 1, len(header)))
        for r, row in enumerate(rows[1:]):
            line_no = numbers[r + 1]
            if len(row) != len(header):
                raise TableError(f"{path}:{line_no}: expected {len(header)} cells, got {len(row)}")
            for c, cell in enumerate(row):
                try:
                    data[r, c] = float(cell)
                except ValueError:
                    raise TableError(
                        f"{path}:{line_no}: column {header[c]!r} holds non-numeric cell {cell!r}"
                    ) from None
        n = data.shape[0]
        fx = np.empty((n, N_COILS, N_MAGNETS))
        fz = np.empty_like(fx)
        ty = np.empty_like(fx)
        tau = np.empty((n, N_COILS))
        for k in range(N_COILS):
            for j in range(N_MAGNETS):
                fx[:, k, j] = data[:, idx[magnet_column(k + 1, j + 1, "Fx")]]
                fz[:, k, j] = data[:, idx[magnet_column(k + 1, j + 1, "Fz")]]
                ty[:, k, j] = data[:, idx[magnet_column(k + 1, j + 1, "Ty")]]
            tau[:, k] = data[:, idx[tau_column(k + 1)]]
        try:
            return cls(data[:, idx["theta_rad"]], fx, fz, ty, tau, provenance)
        except TableError as exc:
            raise TableError(f"{path}: {exc}") from None


PITCH_RANGE_DEG = (0.0, 90.0)
"""Pitch range an imported table must cover, deg (the capsule's, paper III-A)."""


def check_import_layout(path: str | Path) -> None:
    """Refuse a CSV whose header row is not comma-separated (before it is parsed).

    Spreadsheet exports in some locales separate cells by ``;`` (often after a UTF-8
    byte-order mark) or by tabs; read as comma-separated, such a file has one column
    per row, and the reader's complaint would be about a missing column.

    Raises
    ------
    TableError
        Naming the file, the line and the separator found.
    """
    path = Path(path)
    try:
        with path.open(encoding="utf-8-sig", errors="replace") as fh:
            lines = [(n, line) for n, line in enumerate(fh, start=1) if line.strip()][:1]
    except OSError as exc:
        raise TableError(f"{path}: cannot read ({exc.strerror})") from exc
    if not lines:
        return
    number, header = lines[0]
    for sep, name in ((";", "semicolons"), ("\t", "tabs")):
        if sep in header and "," not in header:
            raise TableError(
                f"{path}:{number}: the header row is separated by {name}, not commas; "
                "export the table as comma-separated values with '.' as decimal point"
            )


def check_pitch_coverage(table: ActuationTable, source: str) -> None:
    """Refuse an imported table that does not span :data:`PITCH_RANGE_DEG`, or that
    spans more than a turn.

    Angles written in radians under a ``[deg]`` header span at most 1.571 "deg", and
    degrees under a ``[rad]`` header span up to 90 rad (5157 deg): the message then
    says so.

    Raises
    ------
    TableError
        Naming ``source``, the angle column and the range it covers.
    """
    column = table.provenance.get("angle_column", "theta_rad")
    lo, hi = (math.degrees(float(x)) for x in (table.theta_rad[0], table.theta_rad[-1]))
    want_lo, want_hi = PITCH_RANGE_DEG
    tol = 1e-6
    if hi - lo > 360.0 + tol:
        # A pitch grid beyond a turn is no pitch grid: the spline would run across a
        # handful of its nodes over the capsule's whole range.
        hint = ""
        if "rad" in column.lower() and math.radians(hi) <= 360.0 * (1 + 1e-3):
            hint = (
                f"; its values ({math.radians(lo):.4g} to {math.radians(hi):.4g}) look like "
                "degrees: mark the column [deg] or convert them to radians"
            )
        raise TableError(
            f"{source}: angle column {column!r} covers {lo:.4g} to {hi:.4g} deg, more "
            f"than a turn; the table must cover {want_lo:g} to {want_hi:g} deg{hint}"
        )
    if lo <= want_lo + tol and hi >= want_hi - tol:
        return
    hint = ""
    if "deg" in column.lower() and hi <= math.pi / 2 * (1 + 1e-3):
        hint = (
            f"; its values ({lo:.4g} to {hi:.4g}) look like radians: "
            "mark the column [rad] or convert them to degrees"
        )
    raise TableError(
        f"{source}: angle column {column!r} covers {lo:.4g} to {hi:.4g} deg, but the "
        f"table must cover {want_lo:g} to {want_hi:g} deg{hint}"
    )


def load_table(path: str | Path | None = None) -> ActuationTable:
    """Load an actuation table; ``None`` loads the committed default FE table."""
    return ActuationTable.from_csv(DEFAULT_TABLE_PATH if path is None else path)


class TorqueMap:
    """Continuous per-ampere pitch moment ``tau_k(theta)`` of each coil, plain-float fast path.

    Parameters
    ----------
    table : ActuationTable
        Per-coil tables; interpolated by a C2 cubic spline per coil.

    Notes
    -----
    The spline's piecewise cubic coefficients are kept as nested tuples so that the
    plant's inner loop evaluates them with plain floats (no numpy call per sub-step).
    """

    def __init__(self, table: ActuationTable) -> None:
        self.table = table
        self._spline = CubicSpline(table.theta_rad, table.tau, axis=0, bc_type="not-a-knot")
        c = self._spline.c  # shape (4, n-1, 4 coils): power basis on each interval
        self._knots = tuple(float(x) for x in table.theta_rad)
        self._coef = tuple(
            tuple(tuple(float(c[p, s, k]) for p in range(4)) for k in range(N_COILS))
            for s in range(c.shape[1])
        )
        self.theta_min = self._knots[0]
        self.theta_max = self._knots[-1]
        self._warned = False
        self._grid: tuple[np.ndarray, np.ndarray] | None = None
        steps = np.diff(table.theta_rad)
        # A uniform grid is located by one division instead of a bisection.
        self._uniform_step = float(steps[0]) if np.allclose(steps, steps[0], rtol=1e-9) else 0.0

    def _locate(self, theta: float) -> tuple[int, float]:
        if not math.isfinite(theta):
            raise ValueError(f"TorqueMap: pitch angle is not finite ({theta!r})")
        if theta < self.theta_min or theta > self.theta_max:
            if not self._warned:
                warnings.warn(
                    f"TorqueMap: pitch {math.degrees(theta):.3f} deg outside the table range "
                    f"[{math.degrees(self.theta_min):.1f}, {math.degrees(self.theta_max):.1f}] "
                    "deg; clamped to the nearest end",
                    RuntimeWarning,
                    stacklevel=3,
                )
                self._warned = True
            theta = min(max(theta, self.theta_min), self.theta_max)
        knots = self._knots
        if self._uniform_step:
            s = min(int((theta - knots[0]) / self._uniform_step), len(knots) - 2)
            return s, theta - knots[s]
        lo, hi = 0, len(knots) - 2
        while lo < hi:
            mid = (lo + hi + 1) // 2
            if knots[mid] <= theta:
                lo = mid
            else:
                hi = mid - 1
        return lo, theta - knots[lo]

    def tau_grid(self) -> tuple[np.ndarray, np.ndarray]:
        """The table range on a 0.05 deg grid and ``tau_k`` there: shapes (n,), rad, and
        (n, 4), N m/A (before alpha). Evaluated once, for scans over the whole range."""
        if self._grid is None:
            n = max(1, math.ceil(math.degrees(self.theta_max - self.theta_min) / 0.05))
            theta = np.linspace(self.theta_min, self.theta_max, n + 1)
            self._grid = (theta, np.asarray(self._spline(theta)))
        return self._grid

    def tau_per_amp(self, theta: float) -> tuple[float, float, float, float]:
        """tau_k(theta) for k = 1..4, N m/A (before the scale alpha)."""
        s, x = self._locate(theta)
        out = []
        for a, b, c, d in self._coef[s]:
            out.append(((a * x + b) * x + c) * x + d)
        return (out[0], out[1], out[2], out[3])

    def dtau_per_amp(self, theta: float) -> tuple[float, float, float, float]:
        """d tau_k / d theta for k = 1..4, N m/(A rad); zero slope outside the range (clamped)."""
        clamped = theta < self.theta_min or theta > self.theta_max
        s, x = self._locate(theta)
        if clamped:
            return (0.0, 0.0, 0.0, 0.0)
        out = []
        for a, b, c, _ in self._coef[s]:
            out.append((3 * a * x + 2 * b) * x + c)
        return (out[0], out[1], out[2], out[3])

    def moment_function(
        self, currents: tuple[float, float, float, float]
    ) -> Callable[[float], float]:
        """``theta -> sum_k i_k tau_k(theta)`` (N m, before alpha) for fixed currents.

        The four coils' cubic pieces are combined once per grid interval and cached, so
        a plant step with held currents evaluates one cubic per call.
        """
        coef = self._coef
        c0, c1, c2, c3 = currents
        cache: dict[int, tuple[float, float, float, float]] = {}
        locate = self._locate
        knots, step = self._knots, self._uniform_step
        knot0, last, lo, hi = knots[0], len(knots) - 2, self.theta_min, self.theta_max

        def moment(theta: float) -> float:
            if step and lo <= theta <= hi:  # the common case of _locate, inline
                s = min(int((theta - knot0) / step), last)
                x = theta - knots[s]
            else:
                s, x = locate(theta)
            poly = cache.get(s)
            if poly is None:
                k0, k1, k2, k3 = coef[s]
                poly = cache[s] = (
                    k0[0] * c0 + k1[0] * c1 + k2[0] * c2 + k3[0] * c3,
                    k0[1] * c0 + k1[1] * c1 + k2[1] * c2 + k3[1] * c3,
                    k0[2] * c0 + k1[2] * c1 + k2[2] * c2 + k3[2] * c3,
                    k0[3] * c0 + k1[3] * c1 + k2[3] * c2 + k3[3] * c3,
                )
            a, b, c, d = poly
            return ((a * x + b) * x + c) * x + d

        return moment

    def torque(self, theta: float, currents: tuple[float, float, float, float]) -> float:
        """sum_k i_k tau_k(theta), N m (before alpha)."""
        t = self.tau_per_amp(theta)
        return t[0] * currents[0] + t[1] * currents[1] + t[2] * currents[2] + t[3] * currents[3]
