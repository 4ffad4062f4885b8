"""Observable subspaces as sets of eigenvalues: exact rank arithmetic for Algorithm 1.

An agent's observable subspace ``O_j = rowspace obsv(A, C_j)`` is invariant under
``x^T -> x^T A``. When ``A`` has ``n`` distinct eigenvalues ``lambda_k`` with left
eigenvectors ``w_k`` (``w_k^T A = lambda_k w_k^T``), every such invariant subspace is the span
of the ``w_k`` it contains, so

.. math::

    O_j = \\operatorname{span}\\{w_k : k \\in S_j\\}, \\qquad
    \\dim \\Big(\\sum_{j \\in J} O_j\\Big) = \\Big|\\bigcup_{j \\in J} S_j\\Big|,

because eigenvectors of distinct eigenvalues are independent. Every rank Algorithm 1 needs
(the radius ``P``, the gains of the CN search, the greedy cover and its pruning, all taken
modulo the consumer's own ``O_i``) is then the size of a union of sets: a popcount of bit
masks instead of an SVD, shared by all agents.

The sets are read off the numerical bases and accepted only when that reading is beyond
doubt (:func:`modal_masks`): eigenvalues well separated, a well-conditioned eigenvector
matrix (the independent unions then have principal angles far above ``RANK_TOL``, so the SVD
rule decides the same ranks), and every ``w_k`` either inside ``O_j`` to round-off or far
from it, with exactly ``n_j`` inside. Otherwise (repeated or clustered eigenvalues, e.g. the
paper example's) the caller keeps the SVD path.
"""

from __future__ import annotations

import numpy as np

from fdo.types import Array

__all__ = ["COND_MAX", "IN_TOL", "OUT_TOL", "SEP_MIN", "modal_masks"]

#: A left eigenvector at most this far (unit vector, 2-norm) from ``O_j`` lies in it.
IN_TOL = 1e-8
#: One at least this far from ``O_j`` lies outside; anything between rejects the model.
OUT_TOL = 1e-3
#: Largest condition number of the unit-column eigenvector matrix: the sines of the angles
#: between disjoint eigen-sums stay above ``1 / COND_MAX``, far above ``RANK_TOL`` (1e-9).
COND_MAX = 1e6
#: Smallest eigenvalue gap, relative to ``max(1, max |lambda|)``.
SEP_MIN = 1e-6


def modal_masks(A: Array, bases: list[Array]) -> list[int] | None:
    """Each basis's eigenvalue set ``S_j`` as a bit mask, or ``None`` if not clear-cut.

    Bit ``k`` of ``masks[j]`` is set iff the left eigenvector ``w_k`` of ``A`` lies in
    ``span(bases[j])``; then ``dim(span(bases[J])) = popcount(OR_j masks[j])`` for every
    set ``J`` (module docstring).

    Parameters
    ----------
    A : state matrix, shape ``(n, n)``.
    bases : orthonormal rows of each agent's observable subspace, shapes ``(n_j, n)``.

    Returns
    -------
    One mask per basis (Python ints with ``n`` bits), or ``None`` when the eigenvalues are
    not distinct enough, the eigenvectors are ill-conditioned, some ``w_k`` is neither
    clearly inside nor clearly outside a subspace, or a subspace does not hold exactly
    ``n_j`` of them.
    """
    n = A.shape[0]
    if n == 0 or not np.isfinite(A).all():
        return None
    try:
        lam, V = np.linalg.eig(A.T)  # columns: left eigenvectors of A
    except np.linalg.LinAlgError:
        return None
    scale = max(1.0, float(np.max(np.abs(lam))))
    gap = np.abs(lam[:, None] - lam[None, :]) + np.diag(np.full(n, np.inf))
    if n > 1 and float(gap.min()) <= SEP_MIN * scale:
        return None
    V = V / np.linalg.norm(V, axis=0)
    if not float(np.linalg.cond(V)) <= COND_MAX:
        return None
    E = V.T  # rows w_k^T
    masks: list[int] = []
    for Q in bases:
        if Q.shape[0] == 0:
            masks.append(0)
            continue
        R = E - (E @ Q.T) @ Q
        R = R - (R @ Q.T) @ Q  # twice (Kahan-Parlett): the inside ones at round-off
        r = np.sqrt(np.sum(np.abs(R) ** 2, axis=1))
        inside = r <= IN_TOL
        if bool(np.any(~inside & (r < OUT_TOL))) or int(inside.sum()) != Q.shape[0]:
            return None
        masks.append(sum(1 << int(k) for k in np.flatnonzero(inside)))
    return masks
