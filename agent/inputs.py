"""A known input ``u`` held over each sample (zero-order hold) in the estimator core.

The plant is ``x' = A x + B u``; ``u_k`` holds on ``[t_k, t_{k+1})``. Two pieces of the
observer need the input besides the output:

- each kernel channel (:class:`~fdo.agent.kernel.KernelChannel`): the input's kernel images
  and the step response :func:`step_response` of the channel's canonical model, which makes
  the quadrature of ``y`` exact across the kinks the held input puts into ``y``;
- the agent's prediction over a delay (:class:`HeldInput`): the state moves by the input too,

  .. math:: x(t_k) = e^{A (t_k - t_s)} x(t_s) + F(s, k), \\qquad
      F(s, k) = \\sum_{j=s}^{k-1} e^{A (k-1-j) \\Delta t}\\, G\\, u_j,
      \\qquad G = \\int_0^{\\Delta t} e^{A \\sigma} d\\sigma\\, B,

  the exact ZOH sum (docs/inputs.md).
"""

from __future__ import annotations

import numpy as np

from fdo.discrete import zoh
from fdo.types import Array

__all__ = ["HeldInput", "step_response"]

#: Powers ``e^{A i dt} G`` are made this many at a time as longer delays ask for them.
_POWERS = 512


def step_response(A_z: Array, b: Array, s: Array) -> Array:
    """``phi(s) = e_0^T int_0^s e^{A_z sigma} d sigma b``: the channel's output ``y`` at ``s``
    after a unit step of each input at 0, from rest.

    Parameters
    ----------
    A_z : the channel's companion matrix, shape ``(r, r)``.
    b : the input's gain in the channel's coordinates, ``T_alpha B``, shape ``(r, q)``.
    s : the times (``>= 0``), shape ``(S,)``.

    Returns
    -------
    ``phi``, shape ``(S, q)``.
    """
    out = np.zeros((s.size, b.shape[1]))
    for i, si in enumerate(s.tolist()):
        if si != 0.0:
            out[i] = zoh(A_z, b, float(si))[1][0]
    return out


class HeldInput:
    """The input samples an agent has seen and their effect on the state over a delay.

    Parameters
    ----------
    A : state matrix, shape ``(n, n)``.
    B : input matrix, shape ``(n, q)``.
    dt : sampling period (the hold's length).

    Attributes
    ----------
    Phi, G : the exact ZOH step ``x_{k+1} = Phi x_k + G u_k`` (:func:`fdo.plant.zoh`).
    """

    def __init__(self, A: Array, B: Array, dt: float) -> None:
        self.n, self.q = B.shape
        self.Phi, self.G = zoh(A, B, dt)
        # [G, e^{A dt} G, e^{2 A dt} G, ...] side by side: F is one product with the window.
        self._H = self.G.copy()
        self._u = np.zeros((0, self.q))  # u_j for j = first .. first + len - 1
        self.first = 0
        self.count = 0  # samples seen: u_0 .. u_{count-1}

    def push(self, k: int, u: Array) -> None:
        """Record ``u_k``, the input held on ``[t_k, t_{k+1})``.

        Parameters
        ----------
        k : the sample index, consecutive from 0.
        u : the input, shape ``(q,)``.

        Raises
        ------
        ValueError
            If ``k`` is not the next sample or ``u`` has the wrong shape.
        """
        uk = np.asarray(u, dtype=np.float64)
        if uk.shape != (self.q,):
            raise ValueError(f"u: expected shape ({self.q},), found {uk.shape}")
        if k != self.count:
            raise ValueError(f"u: sample {k} given, sample {self.count} expected")
        size = self.count - self.first
        if size == self._u.shape[0]:  # grow by doubling: amortised O(1) per sample
            grown = np.zeros((max(64, 2 * size), self.q))
            grown[:size] = self._u[:size]
            self._u = grown
        self._u[size] = uk
        self.count += 1

    def drop_before(self, s: int) -> None:
        """Forget ``u_j`` for ``j < s`` (no prediction will start before ``s``)."""
        cut = min(s, self.count) - self.first
        if cut > 0:
            self._u = self._u[cut:].copy()
            self.first += cut

    def _powers(self, L: int) -> Array:
        """``[G, e^{A dt} G, ..., e^{A (L-1) dt} G]``, shape ``(n, L q)``."""
        H, q = self._H, self.q
        if H.shape[1] < L * q:
            more = [H]
            last = H[:, -q:]
            for _ in range(max(_POWERS, L - H.shape[1] // q)):
                last = self.Phi @ last
                more.append(last)
            H = self._H = np.hstack(more)
        return H[:, : L * q]

    def forced(self, s: int, k: int) -> Array:
        """``F(s, k) = sum_{j=s}^{k-1} e^{A (k-1-j) dt} G u_j``: the input's part of
        ``x(t_k) - e^{A (t_k - t_s)} x(t_s)``.

        A direct sum over the ``k - s`` held samples, no recursion: rounding does not
        accumulate from one prediction to the next, and an unstable ``A`` amplifies nothing
        but the true response.

        Parameters
        ----------
        s : the sample the prediction starts from, ``first <= s <= k``.
        k : the sample predicted to, ``k <= count``.

        Returns
        -------
        ``F(s, k)``, shape ``(n,)`` (zeros for ``s = k``).

        Raises
        ------
        ValueError
            If an input sample of ``[s, k)`` was not seen or was dropped.
        """
        L = k - s
        if L == 0:
            return np.zeros(self.n)
        if s < self.first or k > self.count or L < 0:
            raise ValueError(
                f"u: samples {s} .. {k - 1} asked for, {self.first} .. {self.count - 1} held"
            )
        a = s - self.first
        window = self._u[a : a + L][::-1].reshape(-1)  # u_{k-1}, ..., u_s
        return np.asarray(self._powers(L) @ window, dtype=np.float64)
