"""The MPC's sparse QP and its exact solvers: the equality-constrained part, the QP over
the inputs.

:class:`EqualityKkt` solves the equality-constrained part of the sparse QP;
:class:`InputQp` eliminates the states and solves the QP with its bounds by DAQP;
:class:`SparseMpcQp` is the MPC's sparse QP they solve, its structure built once.

The equality-constrained part of a sparse QP, solved exactly by one LU of its KKT matrix
-----------------------------------------------------------------------------------------

For the QP ``min 1/2 z'Pz + q'z`` subject to ``E z = b`` (the first ``n_eq`` rows of
the constraint matrix) and bounds on the other rows, the minimiser of the
equality-constrained problem solves the KKT system::

    [ P  E' ] [ z      ]   [ -q ]
    [ E  0  ] [ lambda ] = [  b ]

If that z also satisfies the other rows' bounds, it is the QP's optimum (the
problem is convex and no inequality is active), exact to rounding where an
iterative solver stops at its tolerance. The KKT matrix depends only on P and E,
so it is factorised once per model and each step costs one pair of triangular
solves. Ordered by reverse Cuthill-McKee, the KKT matrix of an MPC (states, inputs
and multipliers of one stage next to each other) is banded with a bandwidth of a few
stages' size whatever the horizon, so the factorisation is LAPACK's banded LU with
partial pivoting (``dgbtrf``, ``dgbtrs``): O(n b^2) for n unknowns and bandwidth b.

The QP over the inputs
----------------------
With the dynamics ``x_{j+1} = A x_j + B u_j + d`` from ``x_0`` eliminated, the stacked
states are ``X = Phi x_0 + Psi d + Gamma u``, and a cost ``1/2 X' P_x X + q_x' X +
1/2 u' P_u u + q_u' u`` (no cross terms between states and inputs) becomes
``1/2 u' H u + f' u`` with ``H = Gamma' P_x Gamma + P_u`` and ``f = Gamma' (P_x X_free
+ q_x) + q_u``, ``X_free = Phi x_0 + Psi d``. Over N_p inputs with their amplitude
bounds and slew rows this is a small dense QP, which a dual active-set method solves
exactly, warm-started from the last active set (DAQP, Arnstrom, Bemporad and Axehill,
IEEE TAC 67(8), 2022). Its answer is taken only when its set-up or update succeeded and
the inputs meet their bounds: a model linearised where the pattern barely acts (near
90 deg) makes H so badly conditioned that DAQP reports optima off the bounds, and its
warm start then carries the error into the next, well conditioned problems; a refused
answer leaves the step to OSQP and the next one to a new workspace.
"""

from __future__ import annotations

import functools

import daqp
import numpy as np
import scipy.sparse as sp
from scipy.linalg.lapack import dgbtrf, dgbtrs
from scipy.sparse.csgraph import reverse_cuthill_mckee


class EqualityKkt:
    """KKT factorisation of ``min 1/2 z'Pz + q'z s.t. E z = b``, E from a CSC structure.

    Parameters
    ----------
    P_upper : scipy.sparse.csc_matrix
        Upper triangle of the cost matrix P (OSQP's convention), shape (n, n).
    A : scipy.sparse.csc_matrix
        The full constraint matrix, shape (m, n); its first ``n_eq`` rows are E. Only
        its structure is used: values come with :meth:`factor`, in A's CSC order.
    n_eq : int
        Number of equality rows.
    """

    def __init__(self, P_upper: sp.csc_matrix, A: sp.csc_matrix, n_eq: int) -> None:
        n = P_upper.shape[0]
        self.n, self.n_eq = n, n_eq
        P_full = (P_upper + P_upper.T - sp.diags(P_upper.diagonal())).tocsc()
        # Code every entry by its source, assemble once, and keep where each one lands.
        coded_p = P_full.copy()
        coded_p.data = -np.arange(1, P_full.nnz + 1, dtype=float)
        coded_a = sp.csc_matrix(
            (np.arange(1, A.nnz + 1, dtype=float), A.indices, A.indptr), shape=A.shape
        )[:n_eq]
        K = sp.bmat([[coded_p, coded_a.T], [coded_a, None]], format="csc")
        code = K.data.astype(int)
        pos_a, pos_p = np.flatnonzero(code > 0), np.flatnonzero(code < 0)
        self._src_a = code[pos_a] - 1
        self._p_values = P_full.data[-code[pos_p] - 1]
        # Banded storage of the reordered matrix: where each CSC entry of K goes.
        size = n + n_eq
        perm = reverse_cuthill_mckee(K.tocsr(), symmetric_mode=True)
        where = np.empty(size, dtype=int)
        where[perm] = np.arange(size)  # old index -> position in the reordered matrix
        cols = np.repeat(np.arange(size), np.diff(K.indptr))
        r, c = where[K.indices], where[cols]
        self.bandwidth = int(np.max(np.abs(r - c)))
        kl = ku = self.bandwidth
        self._band_shape = (2 * kl + ku + 1, size)
        band_index = (kl + ku + r - c) * size + c
        self._band_p, self._band_a = band_index[pos_p], band_index[pos_a]
        self._perm = perm
        self._size = size
        self._rhs = np.zeros(size)
        self._lu: tuple[np.ndarray, np.ndarray] | None = None

    def factor(self, a_values: np.ndarray) -> None:
        """Factorise the KKT matrix for the constraint values ``a_values`` (A's CSC order).

        Raises
        ------
        RuntimeError
            The KKT matrix is singular (E without full row rank, or P not positive
            definite on E's null space).
        """
        band = np.zeros(self._band_shape[0] * self._band_shape[1])
        band[self._band_p] = self._p_values
        band[self._band_a] = a_values[self._src_a]
        b = self.bandwidth
        lu, piv, info = dgbtrf(band.reshape(self._band_shape), b, b, overwrite_ab=1)
        if info != 0:
            raise RuntimeError(
                f"EqualityKkt: the KKT matrix is singular (LAPACK dgbtrf info {info})"
            )
        self._lu = (lu, piv)

    def solve(self, q: np.ndarray, b: np.ndarray) -> np.ndarray:
        """The minimiser z (shape (n,)) of the equality-constrained QP for cost q and E z = b."""
        if self._lu is None:
            raise RuntimeError("EqualityKkt.solve before factor")
        rhs = self._rhs
        rhs[: self.n] = -q
        rhs[self.n :] = b
        lu, piv = self._lu
        y, info = dgbtrs(lu, self.bandwidth, self.bandwidth, rhs[self._perm], piv)
        if info != 0:
            raise RuntimeError(f"EqualityKkt: LAPACK dgbtrs info {info}")
        z = np.empty(self._size)
        z[self._perm] = y
        return z[: self.n]


FEASIBILITY_TOL = 1e-6
"""Largest violation of a bound, A, accepted in DAQP's answer: its default primal
feasibility tolerance."""


@functools.lru_cache(maxsize=8)
def _toeplitz_index(N: int, nx: int) -> np.ndarray:
    """Where Gamma's elements stand in ``[0; B; A B; ..; A^(N-1) B]`` flattened (element 0
    is the zero), shape (N nx, N): row ``r = j nx + s``, column m reads ``(A^(j-m) B)_s``,
    element ``1 + r - m nx`` if m <= j, else the zero."""
    r = np.arange(N * nx)[:, None]
    m = np.arange(N)[None, :]
    k = r - m * nx
    index = np.where(k >= 0, k + 1, 0)
    index.setflags(write=False)
    return index


def condense(A: np.ndarray, B: np.ndarray, N: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The stacked prediction of ``x_{j+1} = A x_j + B u_j + d`` over N steps.

    Returns (Phi, Psi, Gamma), shapes (N nx, nx), (N nx, nx), (N nx, N), with
    ``[x_1; ..; x_N] = Phi x_0 + Psi d + Gamma [u_0; ..; u_N-1]``: block j of Phi is
    ``A^(j+1)``, of Psi ``sum_{k<=j} A^k``, and block (j, m) of Gamma ``A^(j-m) B``
    (zero for m > j).
    """
    nx = A.shape[0]
    # A^j, j = 0..N, by doubling: with A^0..A^(n-1) known, A^(n-1) A^k for k = 1..n-1.
    stacked = np.empty((N + 1, nx, nx))
    stacked[0] = np.eye(nx)
    if N:
        stacked[1] = A
    n = 2
    while n <= N:
        m = min(n - 1, N + 1 - n)
        stacked[n : n + m] = stacked[n - 1] @ stacked[1 : m + 1]
        n += m
    Phi = stacked[1:].reshape(N * nx, nx)
    Psi = np.cumsum(stacked[:-1], axis=0).reshape(N * nx, nx)
    # Gamma is block Toeplitz in the columns A^k B: one gather from them, led by a zero.
    columns = np.zeros(N * nx + 1)
    columns[1:] = (stacked[:-1] @ B[:, 0]).ravel()
    return Phi, Psi, columns[_toeplitz_index(N, nx)]


class InputQp:
    """The sparse MPC QP with its states eliminated, on one DAQP workspace.

    Parameters
    ----------
    P_upper : scipy.sparse.csc_matrix
        Upper triangle of the sparse QP's cost over ``z = [x_1..x_N, u_0..u_N-1]``,
        shape (N nx + N, N nx + N); no state-input cross terms.
    n_x : int
        States per stage, nx.
    D : numpy.ndarray
        The rows bounded besides the inputs' own bounds, over u, shape (m, N) (the
        slew rows ``u_0`` and ``u_j - u_j-1``).
    """

    def __init__(self, P_upper: sp.csc_matrix, n_x: int, D: np.ndarray) -> None:
        P = (P_upper + P_upper.T - sp.diags(P_upper.diagonal())).toarray()
        N = D.shape[1]
        n_s = N * n_x
        if P.shape != (n_s + N, n_s + N) or np.any(P[:n_s, n_s:]):
            raise ValueError("InputQp: the cost must be over [states, inputs] without cross terms")
        self.N, self.n_x, self._n_s = N, n_x, n_s
        self._px = np.diag(P[:n_s, :n_s]).copy()
        if np.any(P[:n_s, :n_s] != np.diag(self._px)):
            raise ValueError("InputQp: the state cost must be diagonal")
        self._Pu = P[n_s:, n_s:]
        self._D = np.ascontiguousarray(D, dtype=float)
        self._solver = daqp.Model()
        self._ready = self._h_new = False
        self.key: object = None
        self.singular = False
        """H is not positive definite (no input weight): :meth:`solve` declines (flag 0)."""

    def set_model(self, key: object, A: np.ndarray, B: np.ndarray) -> None:
        """Condense for the model ``(A, B)`` (nx x nx, nx x 1) named ``key``."""
        self._Phi, self._Psi, G = condense(A, B, self.N)
        self._Gamma = G
        self._H = G.T @ (self._px[:, None] * G) + self._Pu
        self._h_new = True
        self.key = key
        try:  # DAQP needs H positive definite (it is with a positive input weight)
            np.linalg.cholesky(self._H)
            self.singular = False
        except np.linalg.LinAlgError:
            self.singular = True

    def solve(
        self, x0: np.ndarray, d: np.ndarray, q: np.ndarray, lo: np.ndarray, hi: np.ndarray
    ) -> tuple[np.ndarray | None, int]:
        """The optimal inputs and DAQP's exit flag (1: optimal). Else None inputs, with
        DAQP's flag, a negative one for a failed set-up or update, or 0 for a singular H
        or an answer off its bounds (:meth:`_decline`).

        Parameters
        ----------
        x0, d : numpy.ndarray
            Initial state and the model's affine term, shape (nx,).
        q : numpy.ndarray
            The sparse QP's linear cost over z, shape (N nx + N,).
        lo, hi : numpy.ndarray
            Bounds of the inputs then of the rows D, shape (N + m,).
        """
        if self.singular:
            return None, 0
        n_s = self._n_s
        free = self._Phi @ x0 + self._Psi @ d
        # The workspace may refer to the arrays it was given: keep them alive.
        self._data = f, up, low = (
            self._Gamma.T @ (self._px * free + q[:n_s]) + q[n_s:],
            np.array(hi, dtype=float),
            np.array(lo, dtype=float),
        )
        if not self._ready:
            status = int(self._solver.setup(self._H, f, self._D, up, low)[0])
        elif self._h_new:
            status = int(self._solver.update(H=self._H, f=f, bupper=up, blower=low))
        else:
            status = int(self._solver.update(f=f, bupper=up, blower=low))
        if status < 0:
            return self._decline(status)
        self._ready, self._h_new = True, False
        u, _, flag, _ = self._solver.solve()
        u = np.asarray(u, dtype=float)
        if flag != 1 or not np.all(np.isfinite(u)):
            return self._decline(int(flag))
        rows = np.concatenate((u, self._D @ u))  # the inputs, then the rows D
        if np.any(rows > up + FEASIBILITY_TOL) or np.any(rows < low - FEASIBILITY_TOL):
            return self._decline(0)  # "optimal" off its own bounds: a badly conditioned H
        return u, 1

    def _decline(self, flag: int) -> tuple[None, int]:
        """Refuse the step's answer and start the next step on a new workspace.

        With a badly conditioned H (a model linearised where the pattern barely acts)
        DAQP's set-up or update fails, or its solve reports an optimum that misses the
        bounds; its working set is then stale, and later solves on the same workspace,
        of well conditioned problems too, report optima that miss their bounds or are not
        optimal. A new workspace solves them as a first solve would.
        """
        self._ready = False
        self._solver = daqp.Model()
        return None, flag


class SparseMpcQp:
    """The MPC's sparse QP over ``z = [x_1..x_N, u_0..u_N-1]`` (paper III-B), built once.

    ``min 1/2 z'Pz + q'z`` subject to ``l <= M z <= u``, with the rows of M: the
    dynamics (``x_1 = A x_0 + d``, then ``x_j+1 - A x_j - B u_j = d``, 3N equality
    rows), the amplitude bounds ``|u_j| <= u_max`` (N) and the slew rows ``u_0`` and
    ``u_j - u_j-1`` within ``du_max`` (N). The cost P is constant: ``Q_theta`` on each
    predicted pitch, ``Q_omega`` on each rate, ``R`` on each input and ``S`` on each
    input change (the first from the previous command, whose linear part is in q).

    Parameters
    ----------
    N : int
        Prediction horizon N_p, steps.
    Q_theta, Q_omega, R, S : float
        Weights per step on theta (1/rad^2), omega (s^2/rad^2), u (1/A^2) and du (1/A^2).
    u_max, du_max : float
        Amplitude bound, A, and slew bound per step, A.

    Attributes
    ----------
    cost_upper : scipy.sparse.csc_matrix
        Upper triangle of P (OSQP's convention).
    constraints : scipy.sparse.csc_matrix
        M with the values of the model ``A = I, B = 0``; :meth:`constraint_values` gives
        a model's values in its CSC order.
    lower, upper, q : numpy.ndarray
        The bounds and the linear cost, the workspace each control step fills in; the
        amplitude and slew bounds are set here but for the first move's.
    slew : numpy.ndarray
        The slew rows over u, shape (N, N).
    """

    n_x = 3
    """States per stage, [theta, omega, i]."""

    def __init__(
        self,
        N: int,
        Q_theta: float,
        Q_omega: float,
        R: float,
        S: float,
        u_max: float,
        du_max: float,
    ) -> None:
        nx = self.n_x
        nz = N * nx + N
        self.N, self.n_eq = N, N * nx
        xi = lambda j, s: (j - 1) * nx + s  # noqa: E731  index of state s of x_j, j >= 1
        ui = lambda j: N * nx + j  # noqa: E731  index of u_j

        P = sp.lil_matrix((nz, nz))
        for j in range(1, N + 1):
            P[xi(j, 0), xi(j, 0)] += 2 * Q_theta
            P[xi(j, 1), xi(j, 1)] += 2 * Q_omega
        for j in range(N):
            P[ui(j), ui(j)] += 2 * R
        # S (u_j - u_{j-1})^2 for j = 0..Np-2, u_{-1} = u_prev (its linear part is in q).
        P[ui(0), ui(0)] += 2 * S
        for j in range(1, N - 1):
            a, b = ui(j - 1), ui(j)
            P[a, a] += 2 * S
            P[b, b] += 2 * S
            P[a, b] -= 2 * S
            P[b, a] -= 2 * S
        self.cost_upper = sp.triu(P.tocsc(), format="csc")

        rows: list[int] = []
        cols: list[int] = []
        slots: list[tuple[str, int, int]] = []  # what each entry holds

        def add(r: int, c: int, slot: tuple[str, int, int]) -> None:
            rows.append(r)
            cols.append(c)
            slots.append(slot)

        for j in range(N):
            for s in range(nx):
                r = j * nx + s
                add(r, xi(j + 1, s), ("one", 0, 0))
                if j > 0:
                    for c in range(nx):
                        add(r, xi(j, c), ("A", s, c))
                add(r, ui(j), ("B", s, 0))
        base = N * nx
        for j in range(N):
            add(base + j, ui(j), ("one", 0, 0))
        base += N
        for j in range(N):
            add(base + j, ui(j), ("one", 0, 0))
            if j > 0:
                add(base + j, ui(j - 1), ("minus_one", 0, 0))
        n_rows = base + N
        coo = sp.coo_matrix(
            (np.arange(1, len(rows) + 1, dtype=float), (rows, cols)), shape=(n_rows, nz)
        )
        csc = coo.tocsc()
        self._perm = csc.data.astype(int) - 1  # CSC position -> entry index
        kinds = [k for k, _, _ in slots]
        self._fixed = np.array([{"one": 1.0, "minus_one": -1.0}.get(k, 0.0) for k in kinds])
        self._a_pos = np.array([n for n, k in enumerate(kinds) if k == "A"], dtype=int)
        self._a_rc = tuple(
            np.array([slots[n][i] for n in self._a_pos], dtype=int) for i in (1, 2)
        )  # no A entry at N = 1: an empty index, still of integers
        self._b_pos = np.array([n for n, k in enumerate(kinds) if k == "B"], dtype=int)
        self._b_row = np.array([slots[n][1] for n in self._b_pos], dtype=int)
        csc.data = self.constraint_values(np.eye(nx), np.zeros((nx, 1)))
        self.constraints = csc
        self.slew = np.eye(N) - np.eye(N, k=-1)  # the slew rows: u_0, then u_j - u_j-1
        self.lower = np.zeros(n_rows)
        self.upper = np.zeros(n_rows)
        self.lower[N * nx : N * nx + N], self.upper[N * nx : N * nx + N] = -u_max, u_max
        self.lower[N * nx + N :], self.upper[N * nx + N :] = -du_max, du_max
        self.q = np.zeros(nz)

    def constraint_values(self, A: np.ndarray, B: np.ndarray) -> np.ndarray:
        """The values of M in its CSC order for the model (A_k (3, 3), B_k (3, 1))."""
        vals = self._fixed.copy()
        vals[self._a_pos] = -A[self._a_rc]
        vals[self._b_pos] = -B[self._b_row, 0]
        return vals[self._perm]

    def within_bounds(self, u: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> bool:
        """Do the inputs ``u`` (A) meet the amplitude and slew rows' bounds ``lo``, ``hi``
        (over all rows of M)?"""
        N = self.N
        rows = np.empty(2 * N)  # [u_j, u_j - u_j-1]: the amplitude and slew rows
        rows[:N] = u
        rows[N:] = u
        rows[N + 1 :] -= u[:-1]
        base = self.n_eq
        return bool(np.all(rows >= lo[base:]) and np.all(rows <= hi[base:]))
