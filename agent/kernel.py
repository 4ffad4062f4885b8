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

With a known input (``z' = A_z z + b u``, ``b = T_alpha B``, ``u`` held over each sample) the
identity gains the input's kernel images (docs/inputs.md):

.. math::

    \\Gamma(t) z = \\Lambda(t) + \\mu(t), \\qquad
    \\mu_h = \\sum_{q=0}^{r-1} (-1)^{r-1-q} [V_{K_h^{(r-1-q)}} b_q u](t)
        = \\sum_k c_k P_{hk} \\cdot J_{hk},

with ``P_hk = sum_q (-beta_hk)^{r-1-q} b_q`` and ``J_hk = int_0^t e^{-omega_h (t-tau)}
e^{-k omega_bar tau} u(tau) dtau``, advanced exactly per held sample. The held input also puts
kinks into ``y`` (``y'`` jumps by ``c B (u_k - u_{k-1})`` at ``t_k``), which the cubic through
four samples would smooth over; the interpolation is corrected by the exact integral of the
channel's step response across each kink inside the window (:func:`kink_weights`).
"""

from __future__ import annotations

from functools import cache
from math import comb

import numpy as np
from scipy.linalg.lapack import dgesv

from fdo.agent.inputs import step_response
from fdo.types import Array

__all__ = [
    "CHUNK",
    "KernelChannel",
    "interval_weights",
    "kink_weights",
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


def kink_weights(
    omega: Array, kwbar: Array, dt: float, nodes: Array, A_z: Array, b: Array
) -> Array:
    """What a held input's kinks in ``y`` add to one interval's integrals, by input sample.

    On the window ``[nu_0, nu_d]`` (the interpolation nodes, in units of ``dt`` relative to
    the interval's start) the output is an entire function plus, for each interior node
    ``kappa``, the step response ``rho_kappa(s) = phi(s - kappa) (u_kappa - u_{kappa-1})``
    from ``kappa`` on (:func:`fdo.agent.inputs.step_response`). The interpolant reproduces the
    entire part; of each ``rho_kappa`` it integrates the interpolant of its node values, so
    the correction is the exact integral minus that:

    .. math:: C_{hk,\\kappa} = \\int_0^{\\Delta t} e^{-\\omega_h (\\Delta t - s)}
        e^{-k\\bar\\omega s} \\rho_\\kappa(s)\\, ds - \\sum_j W_{hkj} \\rho_\\kappa(\\nu_j),

    by Gauss-Legendre, as :func:`interval_weights` (``rho_kappa`` is entire on the interval).
    Then ``I_hk <- ... + e_k(t_start) sum_j V[h, k, j] . u_{nu_j}``.

    Parameters
    ----------
    omega, kwbar, dt, nodes : as for :func:`interval_weights` (consecutive integers).
    A_z : the channel's companion matrix, shape ``(r, r)``.
    b : the input's gain ``T_alpha B``, shape ``(r, q)``.

    Returns
    -------
    ``V``, shape ``(r, r + 1, len(nodes) - 1, q)``: weights on the inputs held from the
    window's nodes ``nu_0 .. nu_{d-1}``.
    """
    x, w = _gauss_legendre(_GL_POINTS)
    sg = 0.5 * (x + 1.0)
    wg = 0.5 * w * dt
    nu = np.asarray(nodes, dtype=np.float64)
    W = interval_weights(omega, kwbar, dt, nu)
    E = np.exp(-omega[:, None, None] * dt * (1.0 - sg)[None, None, :]) * np.exp(
        -kwbar[None, :, None] * dt * sg[None, None, :]
    )  # (r, r+1, G)
    d = nu.size - 1
    V = np.zeros((omega.size, kwbar.size, d, b.shape[1]))
    for jk in range(1, d):
        kappa = float(nu[jk])
        C = np.zeros((omega.size, kwbar.size, b.shape[1]))
        if kappa <= 0.0:  # rho_kappa lives on the whole interval [0, 1]
            phi = step_response(A_z, b, (sg - kappa) * dt)
            C += np.einsum("hkg,gl,g->hkl", E, phi, wg)
        later = nu > kappa
        phi_nodes = step_response(A_z, b, (nu[later] - kappa) * dt)
        C -= np.einsum("hkj,jl->hkl", W[:, :, later], phi_nodes)
        V[:, :, jk] += C
        V[:, :, jk - 1] -= C
    return V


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
    b : the known input's gain in the channel's coordinates, ``T_alpha B``, shape ``(r, q)``;
        then every :meth:`update` takes the sample's input too. ``None``: no input (the
        numbers are those of a channel built before inputs existed, bit for bit).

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
        b: Array | None = None,
    ) -> None:
        r = int(np.asarray(a).size)
        self._a = np.asarray(a, dtype=np.float64)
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
        self._scalar = r == 1 and b is None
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
        self._init_input(om, r, b)

    def _init_input(self, om: Array, r: int, b: Array | None) -> None:
        """The input's weights and state (docs/inputs.md); nothing without an input."""
        self.b = None if b is None else np.array(b, dtype=np.float64).reshape(r, -1)
        q = 0 if self.b is None else self.b.shape[1]
        self.q = q
        R, d = r * (r + 1), self.deg
        self._et = np.zeros((0, R))  # e_k(t_{m-1}) tiled h-major, by the chunk's rows
        self._J = np.zeros((R, q))  # J_hk = int e^{-omega_h (t - tau)} e_k(tau) u(tau) dtau
        self._ubuf = np.zeros((_YBUF, q))  # held inputs u_0 .. u_m by their sample (ring)
        self._uwin: list[Array] = []  # the start-up inputs
        self._mu = np.zeros((r, R * q))  # mu = _mu J (flattened)
        self._V: list[Array] = []  # kink corrections, as W: per start-up interval, then steady
        self._wu = np.zeros(R)  # w_hk: one held sample's integral, e_k factored out
        if self.b is None:
            return
        A_z = np.zeros((r, r))
        A_z[:, 0] = np.asarray(self._a)[::-1]
        A_z[: r - 1, 1:] += np.eye(r - 1)
        self._wu = interval_weights(om, self.kwbar, self.dt, np.zeros(1)).reshape(R)
        # P_hk = sum_q (-beta_hk)^{r-1-q} b_q: mu_h = sum_k c_k P_hk . J_hk.
        P = np.zeros((r, r + 1, q))
        for qq in range(r):
            P += (-self.beta[:, :, None]) ** (r - 1 - qq) * self.b[qq][None, None, :]
        for h in range(r):
            blk = self.c[:, None] * P[h]  # (r+1, q)
            self._mu[h, h * (r + 1) * q : (h + 1) * (r + 1) * q] = blk.reshape(-1)
        self._V = [
            kink_weights(
                om, self.kwbar, self.dt, np.arange(-j, d + 1 - j, dtype=np.float64), A_z, self.b
            ).reshape(R, d * q)
            for j in range(d)
        ]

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
            if self.b is not None:
                self._et = et
        self._chunk0 = c0

    def _row(self, m: int) -> int:
        j = m - self._chunk0
        if not 0 <= j < CHUNK:
            self._tabulate(m)
            j = m - self._chunk0
        return j

    def update(self, y: float, u: Array | None = None) -> None:
        """Consume sample ``y(t_m)``, ``m = 0, 1, ...``: integrate over ``[t_{m-1}, t_m]``.

        .. math:: I_{hk}(t_m) = e^{-\\omega_h \\Delta t} I_{hk}(t_{m-1})
            + e^{-k \\bar\\omega t_{m-1}} \\sum_j W_{hkj}\\, y_{m-d+j}

        with ``y`` interpolated through the newest ``d + 1`` samples (``d`` = 3 cubic, 1
        linear). The first ``d`` samples are only stored; the ``(d+1)``-th integrates the
        first ``d`` intervals at once. With an input, ``I`` also takes the kink corrections
        of the window's held inputs (:func:`kink_weights`) and ``J`` the held ``u_{m-1}``:

        .. math:: J_{hk}(t_m) = e^{-\\omega_h \\Delta t} J_{hk}(t_{m-1})
            + e^{-k \\bar\\omega t_{m-1}} w_{hk}\\, u_{m-1}, \\qquad
            w_{hk} = \\int_0^{\\Delta t} e^{-\\omega_h (\\Delta t - s)} e^{-k\\bar\\omega s} ds.

        Parameters
        ----------
        y : the channel's output at ``t_m = m dt`` (samples must be fed without gaps).
        u : the input ``u_m`` held on ``[t_m, t_{m+1})``, shape ``(q,)``; required with an
            input, ignored without. ``z_hat(t_m)`` depends on ``u_0 .. u_{m-1}`` only.

        Raises
        ------
        ValueError
            If the channel has an input and ``u`` is ``None``.
        """
        if self.b is not None:
            if u is None:
                raise ValueError(f"u: the channel has an input of size {self.q}, none given")
            self._update_input(y, u)
            return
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

    def _update_input(self, y: float, u: Array) -> None:
        """:meth:`update` of a channel with an input (kept apart: the path without one is
        the original arithmetic, bit for bit)."""
        self.m = m = self.m + 1
        d = self.deg
        if m > d:
            j = m - self._chunk0
            if not 0 <= j < CHUNK:
                self._tabulate(m)
                j = m - self._chunk0
            self._j = j
            buf, ubuf = self._ybuf, self._ubuf
            p = self._p + 1
            if p == _YBUF:
                buf[:d] = buf[_YBUF - d :]
                ubuf[:d] = ubuf[_YBUF - d :]
                p = d
            buf[p] = y
            ubuf[p] = u
            self._p = p
            et = self._et[j]
            uwin = ubuf[p - d : p]  # u_{m-d} .. u_{m-1}
            self._s = (
                self.decay * self._s
                + self._we[j].dot(buf[p - d : p + 1])
                + et * self._V[d - 1].dot(uwin.reshape(-1))
            )
            self._J = self.decay[:, None] * self._J + (et * self._wu)[:, None] * uwin[-1][None, :]
            return
        self.window.append(float(y))
        self._uwin.append(np.array(u, dtype=np.float64).reshape(self.q))
        if m == d:
            self._start_up()
            self._j = self._row(m)

    def _start_up(self) -> None:
        d = self.deg
        yv = np.asarray(self.window)
        s = np.zeros(self.r * (self.r + 1))
        uv = np.array(self._uwin, dtype=np.float64).reshape(len(self._uwin), self.q)  # u_0 .. u_d
        flat = uv[:d].reshape(-1)
        J = np.zeros_like(self._J)
        for j in range(d):  # the interval [t_j, t_{j+1}]
            e = np.exp(-self.kwbar * (j * self.dt))
            s = self.decay * s + (self.W[j] @ yv) * np.tile(e, self.r)
            if self.b is not None:
                et = np.tile(e, self.r)
                s = s + et * self._V[j].dot(flat)
                J = self.decay[:, None] * J + (et * self._wu)[:, None] * uv[j][None, :]
        self._s = s
        self._I0, self._I1 = float(s[0]), float(s[1])
        self._ybuf[: d + 1] = yv
        if self.b is not None:
            self._J = J
            self._ubuf[: d + 1] = uv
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

    def input_images(self) -> Array:
        """The input's Volterra images ``xi_u[h, p, l] = [V_{K_h^(p)} u_l](t_m)``, ``p = 0 .. r``.

        .. math:: \\xi^u_{hpl} = \\sum_k c_k \\beta_{hk}^p J_{hkl}(t_m)

        Returns
        -------
        ``xi_u``, shape ``(r, r + 1, q)`` (diagnostics; the step itself uses :meth:`mu`).
        """
        Jk = self._J.reshape(self.r, self.r + 1, self.q)
        p = np.arange(self.r + 1)
        return np.asarray(
            np.einsum("k,hkl,hkp->hpl", self.c, Jk, self.beta[:, :, None] ** p[None, None, :]),
            dtype=np.float64,
        )

    def mu(self) -> Array:
        """``mu(t_m)``, the input's part of ``Gamma z = Lambda + mu`` (zeros without input).

        .. math:: \\mu_h = \\sum_{q=0}^{r-1} (-1)^{r-1-q} [V_{K_h^{(r-1-q)}} b_q u](t_m)

        Returns
        -------
        ``mu``, shape ``(r,)``.
        """
        return np.asarray(self._mu @ self._J.reshape(-1), dtype=np.float64)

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
        """``z_hat(t_m)``: the solution of ``Gamma(t_m) z = Lambda(t_m) + mu(t_m)`` (LU, never
        an inverse; ``mu = 0`` without input).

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
        rhs = self.L.dot(self._s)
        if self.b is not None:
            rhs = rhs + self._mu.dot(self._J.reshape(-1))
        _, _, z, info = dgesv(self._gamma[self._j], rhs)
        if info != 0:
            raise np.linalg.LinAlgError(f"Gamma(t) is singular at t = {self.m * self.dt:g}")
        return z  # type: ignore[no-any-return]
