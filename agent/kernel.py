"""The kernel-based (Volterra, BF-NK) fixed-time observer of one single-output channel.

For a channel of order ``r`` with ``y^{(r)} = sum_p a_p y^{(p)}`` the kernels are

.. math::

    K_h(t, \\tau) = e^{-\\omega_h (t - \\tau)} \\left(1 - e^{-\\bar\\omega \\tau}\\right)^r,
    \\qquad h = 0, \\dots, r-1,

and, expanding the binomial (``c_k = (-1)^k C(r, k)``, ``beta_hk = omega_h - k omega_bar``),
every tau-derivative is a finite sum of exponentials:

.. math::

    K_h^{(p)}(t, \\tau) = \\sum_{k=0}^{r} c_k \\beta_{hk}^p\\,
        e^{-\\omega_h (t-\\tau)} e^{-k \\bar\\omega \\tau}.

So all Volterra images ``xi_hp = [V_{K_h^(p)} y](t)`` are fixed combinations of the
``r (r + 1)`` basis integrals

.. math::

    I_{hk}(t) = \\int_0^t e^{-\\omega_h (t-\\tau)} e^{-k\\bar\\omega\\tau} y(\\tau)\\, d\\tau,
    \\qquad \\xi_{hp} = \\sum_k c_k \\beta_{hk}^p I_{hk}.

Between two samples ``I_hk`` is advanced *exactly* for ``y`` polynomial between samples
(Lagrange interpolation through the newest samples: linear, or cubic through four), with
weights computed once by Gauss-Legendre quadrature of an entire integrand. That is what keeps
the fixed-time property: ``Gamma`` has a condition number of 1e4-1e6 near ``t_delta``, so
image errors are amplified by that much (a trapezoid step leaves 1e-2 on the paper example,
this leaves ~1e-9).

With ``lambda_h = (-1)^{r-1} xi_{h,r} + sum_p a_p (-1)^p xi_{h,p}`` and the row
``gamma_h = [(-1)^{r-1} K_h^{(r-1)}(t,t), ..., K_h(t,t)]``, the canonical state satisfies
``Gamma(t) z = Lambda(t)`` for all ``t > 0``, and ``z_hat = solve(Gamma, Lambda)`` is exact for
``t >= t_delta``. ``lambda_h`` collapses to ``-sum_k c_k chi(k omega_bar - omega_h) I_hk`` with
``chi(s) = s^r - sum_p a_p s^p`` the characteristic polynomial, which is how it is computed.
"""

from __future__ import annotations

from math import comb

import numpy as np
from scipy.linalg.lapack import dgesv

from topology.observability import Array

#: Nodes used for the interpolation weights (Gauss-Legendre on one sample interval).
_GL_POINTS = 16
#: Steps of e^{-k omega_bar t} and Gamma(t) tabulated at a time.
_CHUNK = 1024


def _lagrange(nodes: Array, s: Array) -> Array:
    """Lagrange basis polynomials through ``nodes`` evaluated at ``s``: (len(nodes), len(s))."""
    L = np.ones((nodes.size, s.size))
    for j, xj in enumerate(nodes):
        for m, xm in enumerate(nodes):
            if m != j:
                L[j] *= (s - xm) / (xj - xm)
    return L


def interval_weights(omega: Array, kwbar: Array, dt: float, nodes: Array) -> Array:
    """``W[h, k, j] = int_0^dt e^{-omega_h (dt - s)} e^{-kwbar_k s} l_j(s) ds``.

    ``l_j`` are the Lagrange polynomials through ``nodes`` (in units of ``dt``, relative to the
    start of the interval, oldest first). Gauss-Legendre with 16 points integrates these
    entire functions to machine precision for any ``(omega + kwbar) dt`` of practical size.
    """
    x, w = np.polynomial.legendre.leggauss(_GL_POINTS)
    s = 0.5 * (x + 1.0)  # in units of dt
    w = 0.5 * w * dt
    L = _lagrange(np.asarray(nodes, dtype=np.float64), s)
    E = np.exp(-omega[:, None, None] * dt * (1.0 - s)[None, None, :]) * np.exp(
        -kwbar[None, :, None] * dt * s[None, None, :]
    )  # (r, r+1, G)
    return np.asarray(np.einsum("hkg,jg,g->hkj", E, L, w), dtype=np.float64)


class KernelChannel:
    """Fixed-time observer of one channel; feed it every sample, read ``z_hat`` after ``t_delta``.

    Parameters
    ----------
    a : characteristic coefficients ``a_0 .. a_{r-1}``.
    omega : ``omega_h``, at least ``r`` distinct positive values (the first ``r`` are used).
    omega_bar : the common ``omega_bar``.
    dt : sampling period.
    interpolation : ``"cubic"`` (default) or ``"linear"`` between samples. The cubic needs
        four samples: the first three intervals are integrated once ``y_3`` is in, through
        ``y_0 .. y_3``, so ``z_hat`` is available from the fourth sample on.
    """

    def __init__(
        self,
        a: Array,
        omega: list[float],
        omega_bar: float,
        dt: float,
        interpolation: str = "cubic",
    ) -> None:
        r = int(np.asarray(a).size)
        self.r = r
        self.dt = dt
        om = np.asarray(omega[:r], dtype=np.float64)
        k = np.arange(r + 1, dtype=np.float64)
        self.kwbar = k * omega_bar
        c = np.array([(-1) ** j * comb(r, j) for j in range(r + 1)], dtype=np.float64)
        beta = om[:, None] - self.kwbar[None, :]  # (r, r+1)
        s = -beta  # chi(s) = s^r - sum_p a_p s^p at s = -beta
        chi = s**r - sum(float(a[p]) * s**p for p in range(r))
        Lw = -c[None, :] * chi  # Lambda_h = sum_k Lw[h, k] I[h, k]
        self.c = c
        self.beta = beta
        self.L = np.zeros((r, r * (r + 1)))
        for h in range(r):
            self.L[h, h * (r + 1) : (h + 1) * (r + 1)] = Lw[h]
        G = np.empty((r, r, r + 1))  # Gamma[h, q] = (-1)^{r-1-q} sum_k c_k beta^{r-1-q} e_k
        for q in range(r):
            p = r - 1 - q
            G[:, q, :] = (-1.0) ** p * c[None, :] * beta**p
        self.G = G
        self.decay = np.repeat(np.exp(-om * dt), r + 1)
        self.deg = 3 if interpolation == "cubic" else 1
        d = self.deg
        # W[j] integrates the interval ending at sample j+1 of the start-up window (j < d), and
        # W[d-1] is the steady one: nodes -d+1 .. 1 relative to the interval's start.
        self.W = [
            interval_weights(
                om, self.kwbar, dt, np.arange(-j, d + 1 - j, dtype=np.float64)
            ).reshape(r * (r + 1), d + 1)
            for j in range(d)
        ]
        self.state = np.zeros(r * (r + 1))
        self.window: list[float] = []
        self.m = -1  # index of the newest sample seen
        self._chunk0 = -(1 << 62)
        self._e = np.zeros((0, r + 1))
        self._gamma = np.zeros((0, r, r))

    def _tabulate(self, m: int) -> None:
        """Tabulate ``e_k(t) = exp(-k omega_bar t)`` (tiled per h) and ``Gamma(t)`` for a chunk."""
        c0 = m - m % _CHUNK
        t = np.arange(c0, c0 + _CHUNK, dtype=np.float64) * self.dt
        e = np.exp(-np.outer(t, self.kwbar))
        self._e = np.tile(e, (1, self.r))
        self._gamma = np.einsum("hqk,mk->mhq", self.G, e)
        self._chunk0 = c0

    def _e_at(self, m: int) -> Array:
        if not 0 <= m - self._chunk0 < _CHUNK:
            self._tabulate(m)
        return self._e[m - self._chunk0]  # type: ignore[no-any-return]

    def update(self, y: float) -> None:
        """Consume sample ``y(t_m)``, ``m = 0, 1, ...``: integrate over ``[t_{m-1}, t_m]``."""
        self.m = m = self.m + 1
        win = self.window
        win.append(float(y))
        d = self.deg
        if m > d:
            del win[0]
            self.state = self.decay * self.state + (self.W[d - 1] @ np.asarray(win)) * self._e_at(
                m - 1
            )
        elif m == d:  # start-up: the first d intervals, all through y_0 .. y_d
            yv = np.asarray(win)
            for j in range(d):
                self.state = self.decay * self.state + (self.W[j] @ yv) * self._e_at(j)

    def images(self) -> Array:
        """The Volterra images ``xi[h, p] = [V_{K_h^(p)} y](t_m)``, ``p = 0 .. r`` (r, r+1)."""
        Ik = self.state.reshape(self.r, self.r + 1)
        p = np.arange(self.r + 1)
        return np.asarray(
            np.einsum("k,hk,hkp->hp", self.c, Ik, self.beta[:, :, None] ** p[None, None, :]),
            dtype=np.float64,
        )

    def lam(self) -> Array:
        """``Lambda(t_m)`` (r,)."""
        return np.asarray(self.L @ self.state, dtype=np.float64)

    def gamma(self) -> Array:
        """``Gamma(t_m)`` (r x r)."""
        self._e_at(self.m)
        return np.asarray(self._gamma[self.m - self._chunk0], dtype=np.float64)

    def z_hat(self) -> Array:
        """``z_hat(t_m)``: the solution of ``Gamma(t_m) z = Lambda(t_m)`` (LU, never an inverse)."""
        if self.m < self.deg:
            raise RuntimeError("z_hat needs at least deg + 1 samples")
        lam = self.L @ self.state
        self._e_at(self.m)
        gam = self._gamma[self.m - self._chunk0]
        if self.r == 1:
            return np.asarray(lam / gam[0], dtype=np.float64)
        _, _, z, info = dgesv(gam, lam)
        if info != 0:
            raise np.linalg.LinAlgError(f"Gamma(t) is singular at t = {self.m * self.dt:g}")
        return np.asarray(z, dtype=np.float64)
