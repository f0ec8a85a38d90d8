"""The equality-constrained part of a sparse QP, solved exactly by one LU of its KKT matrix.

For the QP ``min 1/2 z'Pz + q'z`` subject to ``E z = b`` (the first ``n_eq`` rows of
the constraint matrix) and bounds on the other rows, the minimiser of the
equality-constrained problem solves the KKT system::

    [ P  E' ] [ z      ]   [ -q ]
    [ E  0  ] [ lambda ] = [  b ]

If that z also satisfies the other rows' bounds, it is the QP's optimum (the
problem is convex and no inequality is active), exact to rounding where an
iterative solver stops at its tolerance. The KKT matrix depends only on P and E,
so it is factorised once per model (SuperLU, :func:`scipy.sparse.linalg.splu`) and
each step costs one pair of triangular solves.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import splu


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
        self._pos_a = np.flatnonzero(code > 0)
        self._src_a = code[self._pos_a] - 1
        self._pos_p = np.flatnonzero(code < 0)
        self._p_values = P_full.data[-code[self._pos_p] - 1]
        self._indices, self._indptr, self._shape = K.indices, K.indptr, K.shape
        self._rhs = np.zeros(n + n_eq)
        self._lu: object | None = None

    def factor(self, a_values: np.ndarray) -> None:
        """Factorise the KKT matrix for the constraint values ``a_values`` (A's CSC order).

        Raises
        ------
        RuntimeError
            The KKT matrix is singular (E without full row rank, or P not positive
            definite on E's null space).
        """
        data = np.empty(len(self._indices))
        data[self._pos_p] = self._p_values
        data[self._pos_a] = a_values[self._src_a]
        K = sp.csc_matrix((data, self._indices, self._indptr), shape=self._shape)
        self._lu = splu(K)

    def solve(self, q: np.ndarray, b: np.ndarray) -> np.ndarray:
        """The minimiser z (shape (n,)) of the equality-constrained QP for cost q and E z = b."""
        if self._lu is None:
            raise RuntimeError("EqualityKkt.solve before factor")
        rhs = self._rhs
        rhs[: self.n] = -q
        rhs[self.n :] = b
        return self._lu.solve(rhs)[: self.n]  # type: ignore[attr-defined]
