"""Exact discretisation shared by the plant and the estimator cores (both below every layer
that could host it, and independent of each other: docs/architecture.md)."""

from __future__ import annotations

import numpy as np
from scipy.linalg import expm

from fdo.types import Array

__all__ = ["zoh"]


def zoh(A: Array, B: Array, dt: float) -> tuple[Array, Array]:
    """Exact zero-order-hold discretisation of ``x' = A x + B u``.

    .. math:: \\exp\\left(\\begin{bmatrix} A & B \\\\ 0 & 0 \\end{bmatrix} \\Delta t\\right)
        = \\begin{bmatrix} \\Phi & G \\\\ 0 & I \\end{bmatrix},
        \\qquad \\Phi = e^{A \\Delta t}, \\quad G = \\int_0^{\\Delta t} e^{A s}\\, ds\\, B,

    so ``x_{k+1} = Phi x_k + G u_k`` for ``u`` constant on ``[t_k, t_{k+1})``. One exponential
    of the augmented matrix, not ``A^{-1} (Phi - I) B``: that needs ``A`` invertible and loses
    digits when it is nearly singular.

    Parameters
    ----------
    A : state matrix, shape ``(n, n)``.
    B : input matrix, shape ``(n, q)``.
    dt : the hold's length (the sampling period).

    Returns
    -------
    ``(Phi, G)``, shapes ``(n, n)`` and ``(n, q)``.
    """
    n, q = B.shape
    Aug = np.zeros((n + q, n + q))
    Aug[:n, :n] = A
    Aug[:n, n:] = B
    E = expm(Aug * dt)
    return np.array(E[:n, :n]), np.array(E[:n, n:])
