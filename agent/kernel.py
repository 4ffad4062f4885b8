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

from functools import cache
from math import comb

import numpy as np
from scipy.linalg.lapack import dgesv

from fdo.types import Array

__all__ = [
    "CHUNK",
    "KernelChannel",
    "interval_weights",
]

#: Nodes used for the interpolation weights (Gauss-Legendre on one sample interval).
_GL_POINTS = 16
#: Steps of e^{-k omega_bar t} and Gamma(t) tabulated at a time (0.2-0.3 ms for order 4-5;
#: 1024 at a time was 0.9-1.3 ms at one sample, a wall-clock deadline missed).
CHUNK = 256
#: Length of the ring buffer of samples (d of them are copied every _YBUF - d steps).
_YBUF = 4096


def _lagrange(nodes: Array, s: Array) -> Array:
    """Lagrange basis polynomials through ``nodes`` evaluated at ``s``: (len(nodes), len(s))."""
    ell = np.ones((nodes.size, s.size))  # l_j(s), not the readout matrix L of KernelChannel
    for j, xj in enumerate(nodes):
        for m, xm in enumerate(nodes):
            if m != j:
                ell[j] *= (s - xm) / (xj - xm)
    return ell


@cache
def _gauss_legendre(points: int) -> tuple[Array, Array]:
    """``leggauss(points)``, computed once (an eigenproblem per call; every channel asks)."""
    x, w = np.polynomial.legendre.leggauss(points)
    x.flags.writeable = False
    w.flags.writeable = False
    return x, w


def interval_weights(omega: Array, kwbar: Array, dt: float, nodes: Array) -> Array:
    """``W[h, k, j] = int_0^dt e^{-omega_h (dt - s)} e^{-kwbar_k s} l_j(s) ds``.

    ``l_j`` are the Lagrange polynomials through ``nodes`` (in units of ``dt``, relative to the
    start of the interval, oldest first). Gauss-Legendre with 16 points integrates these
    entire functions to machine precision for any ``(omega + kwbar) dt`` of practical size.
    Then over one interval ``I_hk <- e^{-omega_h dt} I_hk + e_k(t_start) sum_j W[h, k, j] y_j``.

    Parameters
    ----------
    omega : ``omega_h``, shape ``(r,)``.
    kwbar : ``k omega_bar`` for ``k = 0 .. r``, shape ``(r + 1,)``.
    dt : the interval's length (the sampling period).
    nodes : interpolation nodes in units of ``dt`` (e.g. ``-2, -1, 0, 1`` for the steady cubic).

    Returns
    -------
    ``W``, shape ``(r, r + 1, len(nodes))``.
    """
    x, w = _gauss_legendre(_GL_POINTS)
    s = 0.5 * (x + 1.0)  # in units of dt
    w = 0.5 * w * dt
    ell = _lagrange(np.asarray(nodes, dtype=np.float64), s)
    E = np.exp(-omega[:, None, None] * dt * (1.0 - s)[None, None, :]) * np.exp(
        -kwbar[None, :, None] * dt * s[None, None, :]
    )  # (r, r+1, G)
    return np.asarray(np.einsum("hkg,jg,g->hkj", E, ell, w), dtype=np.float64)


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
    phase : the tables of ``e_k`` and ``Gamma`` are made for :data:`CHUNK` samples at a time,
        from the samples ``m = phase mod CHUNK`` (:func:`fdo.agent.core.phase_of`); the values
        are those of any other phase, bit for bit (each is a function of ``m dt`` alone).

    A step is a few numpy calls (the arithmetic is tiny, the calls are not): per chunk of
    samples the steady weights are tabulated already multiplied by ``e_k(t_{m-1})``, beside
    ``Gamma(t_m)``, and the window is a view of a ring buffer of samples, so a step is one
    small matrix-vector product, ``I <- decay o I + (W o e) y_window``, ``Lambda = L I`` and
    one LAPACK solve. A channel of order 1 (two basis integrals, a scalar ``Gamma``) runs in
    plain Python floats instead, where numpy's call overhead would be most of the cost.
    (Advancing ``I e^{k omega_bar t}`` with one constant matrix would save two numpy calls,
    but its growing factors ``e^{-beta dt} > 1`` let rounding accumulate linearly: 20x the
    error after ``t_delta`` on the paper example, so it is not done.)
    """

    def __init__(
        self,
        a: Array,
        omega: list[float],
        omega_bar: float,
        dt: float,
        interpolation: str = "cubic",
        phase: int = 0,
    ) -> None:
        r = int(np.asarray(a).size)
        self.phase = phase % CHUNK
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
        R = r * (r + 1)
        self.L = np.zeros((r, R))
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
            ).reshape(R, d + 1)
            for j in range(d)
        ]
        self.window: list[float] = []  # the start-up samples (the order-1 path: its window)
        self.m = -1  # index of the newest sample seen
        self._scalar = r == 1
        self._s = np.zeros(R)  # I_hk, flattened h-major (r >= 2)
        self._ybuf = np.zeros(_YBUF)  # the newest samples (r >= 2), oldest first from _p - d
        self._p = 0
        # The order-1 path: I_00, I_01 and its constants as Python floats.
        self._I0 = self._I1 = 0.0
        self._w0 = tuple(float(w) for w in self.W[d - 1][0])
        self._w1 = tuple(float(w) for w in self.W[d - 1][1])
        self._dec0 = self._dec1 = float(self.decay[0])
        self._l0, self._l1 = float(self.L[0, 0]), float(self.L[0, 1])
        # Per-chunk tables, by the step's sample m: weights o e_k(t_{m-1}), and Gamma(t_m).
        self._chunk0 = -(1 << 62)
        self._j = 0  # row of sample m
        self._we = np.zeros((0, R, d + 1))
        self._gamma = np.zeros((0, r, r))
        self._e1: list[float] = []  # e_1(t_{m-1}) (order 1)
        self._g: list[float] = []  # Gamma(t_m) (order 1)

    @property
    def state(self) -> Array:
        """The basis integrals ``I_hk(t_m)``, flattened h-major, shape ``(r (r + 1),)``.

        ``I_hk(t) = int_0^t e^{-omega_h (t - tau)} e^{-k omega_bar tau} y(tau) dtau``; zeros
        until the start-up window is full.
        """
        if self._scalar:
            return np.array([self._I0, self._I1])
        return self._s

    def _tabulate(self, m: int) -> None:
        """Tabulate the chunk of steps holding sample ``m``."""
        c0 = m - (m - self.phase) % CHUNK
        t = np.arange(c0 - 1, c0 + CHUNK, dtype=np.float64) * self.dt
        e = np.exp(-np.outer(t, self.kwbar))  # e_k(t_{c0-1}) .. e_k(t_{c0+CHUNK-1})
        self._gamma = np.einsum("hqk,mk->mhq", self.G, e[1:])
        if self._scalar:
            self._e1 = e[:-1, 1].tolist()
            self._g = self._gamma[:, 0, 0].tolist()
        else:
            et = np.tile(e[:-1], (1, self.r))  # (CHUNK, r (r + 1))
            self._we = self.W[self.deg - 1][None, :, :] * et[:, :, None]
        self._chunk0 = c0

    def _row(self, m: int) -> int:
        j = m - self._chunk0
        if not 0 <= j < CHUNK:
            self._tabulate(m)
            j = m - self._chunk0
        return j

    def update(self, y: float) -> None:
        """Consume sample ``y(t_m)``, ``m = 0, 1, ...``: integrate over ``[t_{m-1}, t_m]``.

        .. math:: I_{hk}(t_m) = e^{-\\omega_h \\Delta t} I_{hk}(t_{m-1})
            + e^{-k \\bar\\omega t_{m-1}} \\sum_j W_{hkj}\\, y_{m-d+j}

        with ``y`` interpolated through the newest ``d + 1`` samples (``d`` = 3 cubic, 1
        linear). The first ``d`` samples are only stored; the ``(d+1)``-th integrates the
        first ``d`` intervals at once.

        Parameters
        ----------
        y : the channel's output at ``t_m = m dt`` (samples must be fed without gaps).
        """
        self.m = m = self.m + 1
        d = self.deg
        if m > d:
            j = m - self._chunk0
            if not 0 <= j < CHUNK:
                self._tabulate(m)
                j = m - self._chunk0
            self._j = j
            if self._scalar:
                self._step_scalar(float(y), self._e1[j])
                return
            buf = self._ybuf
            p = self._p + 1
            if p == _YBUF:  # wrap: the newest d samples to the front
                buf[:d] = buf[_YBUF - d :]
                p = d
            buf[p] = y
            self._p = p
            self._s = self.decay * self._s + self._we[j].dot(buf[p - d : p + 1])
            return
        self.window.append(float(y))
        if m == d:  # start-up: the first d intervals, all through y_0 .. y_d
            self._start_up()
            self._j = self._row(m)

    def _start_up(self) -> None:
        d = self.deg
        yv = np.asarray(self.window)
        s = np.zeros(self.r * (self.r + 1))
        for j in range(d):  # the interval [t_j, t_{j+1}]
            e = np.exp(-self.kwbar * (j * self.dt))
            s = self.decay * s + (self.W[j] @ yv) * np.tile(e, self.r)
        self._s = s
        self._I0, self._I1 = float(s[0]), float(s[1])
        self._ybuf[: d + 1] = yv
        self._p = d

    def _step_scalar(self, y: float, e1: float) -> None:
        w0, w1 = self._w0, self._w1
        win = self.window
        win.append(y)
        del win[0]
        if self.deg == 3:
            y0, y1, y2, y3 = win
            a0 = w0[0] * y0 + w0[1] * y1 + w0[2] * y2 + w0[3] * y3
            a1 = w1[0] * y0 + w1[1] * y1 + w1[2] * y2 + w1[3] * y3
        else:
            y0, y1 = win
            a0 = w0[0] * y0 + w0[1] * y1
            a1 = w1[0] * y0 + w1[1] * y1
        # e_0(t) = exp(-0 t) = 1 exactly, so the k = 0 integral needs no factor.
        self._I0 = self._dec0 * self._I0 + a0
        self._I1 = self._dec1 * self._I1 + a1 * e1

    def images(self) -> Array:
        """The Volterra images ``xi[h, p] = [V_{K_h^(p)} y](t_m)``, ``p = 0 .. r``.

        .. math:: \\xi_{hp} = \\sum_k c_k \\beta_{hk}^p I_{hk}(t_m)

        Returns
        -------
        ``xi``, shape ``(r, r + 1)`` (diagnostics; the step itself uses :meth:`lam`).
        """
        Ik = self.state.reshape(self.r, self.r + 1)
        p = np.arange(self.r + 1)
        return np.asarray(
            np.einsum("k,hk,hkp->hp", self.c, Ik, self.beta[:, :, None] ** p[None, None, :]),
            dtype=np.float64,
        )

    def lam(self) -> Array:
        """``Lambda(t_m)``, the right-hand side of ``Gamma z = Lambda``.

        .. math:: \\lambda_h = -\\sum_k c_k \\chi(k \\bar\\omega - \\omega_h) I_{hk}(t_m),
            \\qquad \\chi(s) = s^r - \\sum_p a_p s^p

        Returns
        -------
        ``Lambda``, shape ``(r,)``.
        """
        return np.asarray(self.L @ self.state, dtype=np.float64)

    def gamma(self) -> Array:
        """``Gamma(t_m)``, the matrix of ``Gamma z = Lambda``.

        .. math:: \\Gamma_{hq}(t) = (-1)^{r-1-q} \\sum_k c_k \\beta_{hk}^{r-1-q}
            e^{-k \\bar\\omega t} = (-1)^{r-1-q} K_h^{(r-1-q)}(t, t)

        Returns
        -------
        ``Gamma``, shape ``(r, r)``; zero at ``t = 0`` (the kernels vanish there), ill-conditioned
        near it.
        """
        return np.asarray(self._gamma[self._row(self.m)], dtype=np.float64)

    def z_scalar(self) -> float:
        """``z_hat(t_m)`` of an order-1 channel as a float: ``Lambda / Gamma``.

        Returns
        -------
        ``z_hat = lambda_0(t_m) / Gamma_00(t_m)``.

        Raises
        ------
        RuntimeError
            Before ``deg + 1`` samples were fed.
        ValueError
            If the channel's order is not 1.
        """
        if self.m < self.deg:
            raise RuntimeError("z_hat needs at least deg + 1 samples")
        if not self._scalar:
            raise ValueError(f"z_scalar is for order-1 channels; this one has order {self.r}")
        return (self._l0 * self._I0 + self._l1 * self._I1) / self._g[self._j]

    def z_hat(self) -> Array:
        """``z_hat(t_m)``: the solution of ``Gamma(t_m) z = Lambda(t_m)`` (LU, never an inverse).

        Exact (up to the interpolation of ``y``) for ``t_m >= t_delta``: ``z_hat = z = T_alpha x``.

        Returns
        -------
        ``z_hat``, shape ``(r,)``.

        Raises
        ------
        RuntimeError
            Before ``deg + 1`` samples were fed.
        numpy.linalg.LinAlgError
            If ``Gamma(t_m)`` is exactly singular.
        """

        if self.m < self.deg:
            raise RuntimeError("z_hat needs at least deg + 1 samples")
        if self._scalar:
            return np.array([self.z_scalar()])
        _, _, z, info = dgesv(self._gamma[self._j], self.L.dot(self._s))
        if info != 0:
            raise np.linalg.LinAlgError(f"Gamma(t) is singular at t = {self.m * self.dt:g}")
        return z  # type: ignore[no-any-return]
