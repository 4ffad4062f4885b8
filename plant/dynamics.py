"""The plant ``x' = A x + B u + d_x``, ``y_i = C_i x + d_y,i``, sampled every ``dt``.

The linear part is discretised exactly, ``x_{k+1} = e^{A dt} x_k + G u_k + (disturbance
term)``, with the known input ``u`` held over each sample interval (zero-order hold) and
``G = int_0^dt e^{A s} ds B`` from one exponential of the augmented matrix (:func:`zoh`):

- ``sine``: ``d_x(t) = a sin(nu t)`` on every state. With ``u = [sin(nu t), cos(nu t)]``,
  ``u' = [[0, nu], [-nu, 0]] u`` and the pair ``(x, u)`` is linear, so one matrix
  exponential of the augmented system gives the exact step.
- ``uniform``: ``d_x`` constant over each sample interval, each component uniform in
  ``[-b, b]``: ``x_{k+1} = e^{A dt} x_k + (int_0^dt e^{A s} ds) w_k``.

Output noise is uniform in ``[-b, b]`` per output row. Every agent's noise comes from its own
generator, seeded by ``(seed, agent id)``, and is drawn in fixed blocks, so ``y_i`` is the same
whether 1 or 100 agents run and whether the plant streams or precomputes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

from fdo.discrete import zoh
from fdo.types import Array

__all__ = [
    "NOISE_BLOCK",
    "Disturbance",
    "OutputNoiseStream",
    "Plant",
    "Sensors",
    "zoh",
]

#: Samples of output noise drawn at a time (part of the reproducibility contract).
NOISE_BLOCK = 4096
_OUTPUT_STREAM = 0x0A7
_PROCESS_STREAM = 0x9D5


@dataclass(frozen=True)
class Disturbance:
    """The process disturbance ``d_x``: none, ``a sin(nu t)`` or uniform in ``[-b, b]``.

    ``frequency`` is ``nu`` in rad/s (``omega`` in the scenario's ``[noise.process]``; here
    the kernel's ``omega_h`` keep that name).
    """

    kind: str = "none"  # none | sine | uniform
    amplitude: float = 0.0
    frequency: float = 0.0
    bound: float = 0.0


class Plant:
    """Exact sampled-data model of the plant, stepped one sample at a time.

    .. math:: x_{k+1} = \\Phi x_k + G u_k + B_u [\\sin \\nu t_k; \\cos \\nu t_k] \\ \\text{(sine)}
        \\quad\\text{or}\\quad \\Phi x_k + G u_k + B_w w_k \\ \\text{(uniform)},

    with ``Phi = e^{A dt}``, ``G = int_0^dt e^{A s} ds B`` (the known input ``u_k`` held on
    ``[t_k, t_{k+1})``; no term without ``B``), ``B_u`` from the exponential of the system
    augmented by the oscillator ``u' = [[0, nu], [-nu, 0]] u`` and ``B_w = int_0^dt e^{A s} ds``.
    All of them are blocks of one exponential of the augmented matrix.

    Parameters
    ----------
    A : state matrix, shape ``(n, n)``.
    dt : sampling period.
    x0 : initial state ``x(0)``, shape ``(n,)`` (copied).
    disturbance : the process disturbance ``d_x``.
    seed : seeds the uniform disturbance's generator (its own stream, independent of the
        output noise).
    B : input matrix, shape ``(n, q)``, or ``None`` for an autonomous plant.
    """

    def __init__(
        self,
        A: Array,
        dt: float,
        x0: Array,
        disturbance: Disturbance = Disturbance(),
        seed: int = 0,
        B: Array | None = None,
    ) -> None:
        n = A.shape[0]
        self.n = n
        self.dt = dt
        self.dist = disturbance
        self.B = None if B is None else np.array(B, dtype=np.float64).reshape(n, -1)
        q = 0 if self.B is None else self.B.shape[1]
        self.q = q
        self.G = np.zeros((n, q))
        if disturbance.kind == "none":
            self.Phi = expm(A * dt)
            if self.B is not None:
                self.Phi, self.G = zoh(A, self.B, dt)
        elif disturbance.kind == "sine":
            w = disturbance.frequency
            Aug = np.zeros((n + 2 + q, n + 2 + q))
            Aug[:n, :n] = A
            Aug[:n, n] = disturbance.amplitude  # a * sin(nu t) on every state
            Aug[n, n + 1] = w
            Aug[n + 1, n] = -w
            if self.B is not None:
                Aug[:n, n + 2 :] = self.B
            E = expm(Aug * dt)
            self.Phi = E[:n, :n]
            self.Bu = E[:n, n : n + 2]  # x_{k+1} = Phi x_k + Bu [sin(w t_k), cos(w t_k)]
            self.G = np.array(E[:n, n + 2 :])
        elif disturbance.kind == "uniform":
            Aug = np.zeros((2 * n + q, 2 * n + q))
            Aug[:n, :n] = A
            Aug[:n, n : 2 * n] = np.eye(n)
            if self.B is not None:
                Aug[:n, 2 * n :] = self.B
            E = expm(Aug * dt)
            self.Phi = E[:n, :n]
            self.Bw = E[:n, n : 2 * n]
            self.G = np.array(E[:n, 2 * n :])
            self._rng = np.random.default_rng([seed, _PROCESS_STREAM])
        self.x = np.asarray(x0, dtype=np.float64).copy()
        self.k = 0

    def step(self, u: Array | None = None) -> Array:
        """Return ``x(t_k)`` and advance to ``k + 1`` with ``u`` held over ``[t_k, t_{k+1})``.

        Parameters
        ----------
        u : the input ``u_k``, shape ``(q,)``; required when the plant has ``B``, refused
            when it has not.

        Returns
        -------
        ``x(t_k)``, shape ``(n,)``, for the current ``k`` (0 on the first call).

        Raises
        ------
        ValueError
            If ``u`` is missing, given to a plant without ``B``, or of the wrong size.
        """
        x = self.x
        k = self.k
        nxt = self.Phi @ x
        if self.B is not None:
            if u is None:
                raise ValueError(f"u: the plant has an input of size {self.q}, none given")
            uk = np.asarray(u, dtype=np.float64)
            if uk.shape != (self.q,):
                raise ValueError(f"u: expected shape ({self.q},), found {uk.shape}")
            nxt = nxt + self.G @ uk
        elif u is not None:
            raise ValueError("u: the plant has no input matrix B")
        if self.dist.kind == "sine":
            wt = self.dist.frequency * (k * self.dt)
            nxt = nxt + self.Bu @ np.array([np.sin(wt), np.cos(wt)])
        elif self.dist.kind == "uniform":
            b = self.dist.bound
            nxt = nxt + self.Bw @ self._rng.uniform(-b, b, self.n)
        self.x = nxt
        self.k = k + 1
        return x

    def trajectory(self, count: int, U: Array | None = None) -> Array:
        """``x(t_k)`` for ``k = 0 .. count-1`` (the same numbers :meth:`step` streams).

        Parameters
        ----------
        count : number of samples ``K``; the plant advances by ``K`` steps.
        U : the held inputs ``u_k`` by row, shape ``(K, q)`` (a plant with ``B`` only).

        Returns
        -------
        ``X``, shape ``(K, n)``, row ``k`` = ``x(t_{k0 + k})`` from the current ``k0``.
        """
        if U is None:
            return np.array([self.step() for _ in range(count)])
        return np.array([self.step(U[j]) for j in range(count)])


class OutputNoiseStream:
    """Bounded uniform noise for one agent's outputs, reproducible per ``(seed, agent)``.

    The draws themselves; the scenario's ``[noise.output]`` settings are
    ``fdo.config.scenario.OutputNoise``. Noise is drawn in blocks of :data:`NOISE_BLOCK`
    samples, so the numbers do not depend on how the samples are asked for.

    Parameters
    ----------
    bound : ``b``: each component uniform in ``[-b, b]`` (0: no noise, nothing drawn).
    m : number of output rows of the agent.
    agent : the agent's id (part of the seed).
    seed : the scenario seed.
    """

    def __init__(self, bound: float, m: int, agent: int, seed: int) -> None:
        self.bound = bound
        self.m = m
        self._rng = np.random.default_rng([seed, _OUTPUT_STREAM, agent])
        self._block = np.zeros((0, m))
        self._k0 = 0

    def at(self, k: int) -> Array:
        """Noise of sample ``k``; samples must be asked for in increasing order.

        Parameters
        ----------
        k : sample index, not below the current block's first sample.

        Returns
        -------
        ``d_y,i(t_k)``, shape ``(m,)``.
        """
        if self.bound == 0.0:
            return np.zeros(self.m)
        while k >= self._k0 + self._block.shape[0]:
            self._k0 += self._block.shape[0]
            self._block = self._rng.uniform(-self.bound, self.bound, (NOISE_BLOCK, self.m))
        return np.asarray(self._block[k - self._k0], dtype=np.float64)


class Sensors:
    """All agents' outputs: ``y_i(t_k) = C_i x(t_k) + d_y,i(t_k)``, one noise stream per agent.

    Parameters
    ----------
    C : the agents' output matrices ``C_1 .. C_N``, each ``(m_i, n)`` (a vector is one row).
    bound : output noise bound ``b`` of every row.
    seed : the scenario seed; agent ``i``'s stream is seeded by ``(seed, i)``.
    """

    def __init__(self, C: list[Array] | tuple[Array, ...], bound: float, seed: int) -> None:
        self.C = [np.atleast_2d(Ci) for Ci in C]
        self.noise = [
            OutputNoiseStream(bound, Ci.shape[0], i + 1, seed) for i, Ci in enumerate(self.C)
        ]
        # One product for all agents per sample (a wall-clock plant does this 1000 times a
        # second), each agent's outputs a slice of it.
        self._C_all = np.vstack(self.C)
        ends = np.cumsum([Ci.shape[0] for Ci in self.C]).tolist()
        self._parts = [slice(a, b) for a, b in zip([0, *ends[:-1]], ends, strict=True)]
        self._noisy = bound != 0.0

    def sample(self, k: int, x: Array) -> list[Array]:
        """Every agent's output at sample ``k`` (ask for samples in increasing order).

        Parameters
        ----------
        k : sample index.
        x : ``x(t_k)``, shape ``(n,)``.

        Returns
        -------
        ``[y_1(t_k), ..., y_N(t_k)]``, each of shape ``(m_i,)``.
        """
        y = self._C_all @ x
        if self._noisy:
            y += np.concatenate([nz.at(k) for nz in self.noise])
        else:
            y += 0.0  # as adding zero noise would: -0.0 becomes 0.0
        return [y[p] for p in self._parts]

    def record(self, X: Array) -> list[Array]:
        """Every agent's outputs over a trajectory, samples ``k = 0 .. K-1``.

        Parameters
        ----------
        X : ``x(t_k)`` by row, shape ``(K, n)`` (e.g. :meth:`Plant.trajectory`).

        Returns
        -------
        One ``(K, m_i)`` array ``Y_i`` per agent, row ``k`` = ``y_i(t_k)``.
        """

        ys = [self.sample(k, x) for k, x in enumerate(X)]
        return [np.array([y[i] for y in ys]) for i in range(len(self.C))]
