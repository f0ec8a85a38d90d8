"""The equality-constrained part of a sparse QP, solved exactly by one LU of its KKT matrix.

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
"""

from __future__ import annotations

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
