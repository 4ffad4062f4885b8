"""Accuracy and traffic metrics of a run, typed (pure functions of a :class:`RunRecord`).

Definitions (per agent, ``e_k = |x_hat_i(t_k) - x(t_k)|``, the Euclidean norm):

- ``max_error_after_fixed_time``: ``max e_k`` over ``t_k >= t_delta + tau_bar``;
- ``convergence_time``: the first ``t_c`` after which ``e_k < 1e-6 max_k |x(t_k)|`` holds
  for every remaining sample (``None`` if it never does);
- ``first_estimate_time``: the first ``t_k`` with an estimate (before it, NaN);
- ``rms_steady``: ``sqrt(mean_{k, j} (x_hat_ij - x_j)^2)`` over the steady-state window,
  by default the last half of the run (``steady_window`` says which samples).

Traffic per edge (counted by the edge's receiver): ``floats_per_sample`` averages over the
whole run; ``floats_per_sending_sample`` over the samples from the edge's first message on
(the kernel method sends from ``t_delta``). These two names mean the same everywhere.
"""

from __future__ import annotations

import dataclasses
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from fdo.agent.kalman import kalman_filter
from fdo.config.scenario import Scenario
from fdo.engine.record import AgentRecord, RunRecord
from fdo.engine.traffic import EdgeCount
from fdo.study import reference as refs
from fdo.types import Array

__all__ = [
    "CONVERGED",
    "Accuracy",
    "AgentMetrics",
    "EdgeMetrics",
    "KalmanMetrics",
    "RunMetrics",
    "Totals",
    "error_norms",
    "evaluate",
    "kalman_reference",
    "kalman_run",
    "reference_set",
]

#: Relative threshold of the convergence time.
CONVERGED = 1e-6


def error_norms(xhat: Array, x: Array) -> Array:
    """``|x_hat_i(t_k) - x(t_k)|`` for every agent and sample (N, K); NaN where no estimate."""
    with np.errstate(over="ignore"):  # a diverged estimate's error is inf, not a crash
        return np.asarray(np.linalg.norm(xhat - x[None], axis=-1), dtype=np.float64)


@dataclass(frozen=True)
class Accuracy:
    """How close one estimate came to the truth (see the module docstring)."""

    max_error_after_fixed_time: float | None
    missing_after_fixed_time: int
    convergence_time: float | None
    first_estimate_time: float | None
    rms_steady: float | None

    @classmethod
    def of(
        cls, xhat_i: Array, x: Array, t: Array, k_fixed: int, thr: float, steady: slice
    ) -> Accuracy:
        """The accuracy of estimates ``xhat_i`` (K, n) of ``x`` (K, n)."""
        e = error_norms(xhat_i[None], x)[0]
        K = t.size
        has = ~np.isnan(e)
        first = int(np.argmax(has)) if has.any() else None
        after = e[k_fixed:]
        ok = np.where(np.isnan(e), False, e < thr)
        bad = np.flatnonzero(~ok)
        if bad.size == 0:
            conv: float | None = float(t[0])
        elif bad[-1] < K - 1:
            conv = float(t[bad[-1] + 1])
        else:
            conv = None
        win = xhat_i[steady] - x[steady]
        return cls(
            max_error_after_fixed_time=float(np.nanmax(after)) if has[k_fixed:].any() else None,
            missing_after_fixed_time=int(np.isnan(after).sum()),
            convergence_time=conv,
            first_estimate_time=float(t[first]) if first is not None else None,
            rms_steady=_rms(win) if not np.isnan(win).any() else None,
        )


@dataclass(frozen=True)
class AgentMetrics:
    """One agent: what its runtime counted and how accurate it was."""

    record: AgentRecord
    accuracy: Accuracy
    #: A run with faults: ``max e_k`` after the last fault's recovery (``None``: gone or never).
    max_error_after_recovery: float | None = None
    faulted: bool = False

    @property
    def id(self) -> int:
        return self.record.id

    def to_dict(self) -> dict[str, Any]:
        out = {**self.record.to_dict(), **asdict(self.accuracy)}
        if self.faulted:
            out["max_error_after_recovery"] = self.max_error_after_recovery
        return out

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> AgentMetrics:
        acc = {k: d[k] for k in Accuracy.__dataclass_fields__}
        faulted = "max_error_after_recovery" in d
        after = d.get("max_error_after_recovery")
        return cls(
            AgentRecord.from_dict(d),
            Accuracy(**acc),
            float(after) if after is not None else None,
            faulted,
        )

    def __repr__(self) -> str:
        a = self.accuracy
        return (
            f"AgentMetrics(agent {self.id}: max error after the fixed time "
            f"{_num(a.max_error_after_fixed_time)}, converged at "
            f"{_num(a.convergence_time, 's')}, steady-state RMS {_num(a.rms_steady)})"
        )

    def _repr_html_(self) -> str:
        return _html_table(_AGENT_COLUMNS, [_agent_row(self)])


@dataclass(frozen=True)
class EdgeMetrics:
    """Traffic on one directed edge over a run of ``samples`` samples (``duration`` s)."""

    src: int
    dst: int
    messages: int
    lost: int
    floats: int
    payload_bytes: int
    samples: int
    duration: float
    #: The first sample the edge carried a message for (``None``: never used).
    first_sample: int | None = None
    wire_bytes: int | None = None

    @classmethod
    def of(
        cls,
        edge: tuple[int, int],
        c: EdgeCount,
        samples: int,
        duration: float,
        first: int | None,
    ) -> EdgeMetrics:
        return cls(
            edge[0],
            edge[1],
            c.messages,
            c.lost,
            c.floats,
            c.payload_bytes,
            samples,
            duration,
            first,
            c.wire_bytes,
        )

    @property
    def floats_per_sample(self) -> float:
        """Floats averaged over every sample of the run."""
        return self.floats / self.samples

    @property
    def sending_samples(self) -> int:
        """Samples from the edge's first message to the end of the run."""
        return 0 if self.first_sample is None else self.samples - self.first_sample

    @property
    def floats_per_sending_sample(self) -> float:
        """Floats per sample once the edge is in use (0 for an unused edge)."""
        return self.floats / self.sending_samples if self.sending_samples else 0.0

    def to_dict(self) -> dict[str, Any]:
        d = self.samples
        s = self.duration
        row: dict[str, Any] = {
            "src": self.src,
            "dst": self.dst,
            "messages": self.messages,
            "lost": self.lost,
            "floats": self.floats,
            "payload_bytes": self.payload_bytes,
            "first_sample": self.first_sample,
            "floats_per_sample": self.floats_per_sample,
            "floats_per_sending_sample": self.floats_per_sending_sample,
            "messages_per_sample": self.messages / d,
            "payload_bytes_per_sample": self.payload_bytes / d,
            "messages_per_second": self.messages / s,
            "payload_bytes_per_second": self.payload_bytes / s,
        }
        if self.wire_bytes is not None:
            row["wire_bytes"] = self.wire_bytes
            row["wire_bytes_per_sample"] = self.wire_bytes / d
            row["wire_bytes_per_second"] = self.wire_bytes / s
        return row

    @classmethod
    def from_dict(cls, d: dict[str, Any], samples: int, duration: float) -> EdgeMetrics:
        return cls(
            int(d["src"]),
            int(d["dst"]),
            int(d["messages"]),
            int(d["lost"]),
            int(d["floats"]),
            int(d["payload_bytes"]),
            samples,
            duration,
            d.get("first_sample"),
            d.get("wire_bytes"),
        )


@dataclass(frozen=True)
class Totals:
    """Every edge's traffic added up."""

    messages: int
    lost: int
    floats: int
    floats_per_sample: float
    floats_per_sending_sample: float
    payload_bytes: int
    payload_bytes_per_second: float
    wire_bytes: int | None

    @classmethod
    def of(cls, edges: list[EdgeMetrics]) -> Totals:
        wires = [e.wire_bytes for e in edges]
        return cls(
            messages=sum(e.messages for e in edges),
            lost=sum(e.lost for e in edges),
            floats=sum(e.floats for e in edges),
            floats_per_sample=sum(e.floats_per_sample for e in edges),
            floats_per_sending_sample=sum(e.floats_per_sending_sample for e in edges),
            payload_bytes=sum(e.payload_bytes for e in edges),
            payload_bytes_per_second=sum(e.payload_bytes / e.duration for e in edges),
            wire_bytes=sum(w for w in wires if w is not None)
            if edges and all(w is not None for w in wires)
            else None,
        )


@dataclass(frozen=True)
class KalmanMetrics:
    """A centralised Kalman filter on all outputs (no delay), labelled by its model
    (:mod:`fdo.study.reference`): the accuracy references."""

    model: str
    params: dict[str, float]
    accuracy: Accuracy
    xhat: Array = field(repr=False, compare=False)

    def to_dict(self) -> dict[str, Any]:
        return {"model": self.model, **self.params, **asdict(self.accuracy)}

    @classmethod
    def alongside(
        cls, model: str, params: dict[str, float], xhat: Array, x: Array, t: Array, m: RunMetrics
    ) -> KalmanMetrics:
        """The reference ``xhat`` of the trajectory ``x`` measured as the run ``m`` was (its
        fixed time, threshold and steady window)."""
        k_fixed = round(m.fixed_time / m.dt)
        win = slice(round(m.steady_window[0] / m.dt), round(m.steady_window[1] / m.dt))
        acc = Accuracy.of(xhat, x, t, k_fixed, m.convergence_threshold, win)
        return cls(model, params, acc, xhat)

    @classmethod
    def from_dict(cls, d: dict[str, Any], n: int) -> KalmanMetrics:
        """Inverse of :meth:`to_dict` (the estimates are not in metrics.json: empty)."""
        acc = Accuracy(**{k: d[k] for k in Accuracy.__dataclass_fields__})
        params = {
            k: float(v)
            for k, v in d.items()
            if k not in Accuracy.__dataclass_fields__ and k != "model"
        }
        return cls(str(d.get("model", refs.WHITE_NOISE)), params, acc, np.empty((0, n)))


@dataclass
class RunMetrics:
    """metrics.json of one run, typed. ``extra`` holds what only a swarm knows (clock, run
    id, processes, wire-byte method and check), written as top-level keys."""

    scenario: dict[str, str]
    method: str
    fixed_time: float
    t_delta: float
    tau_bar: float
    dt: float
    duration: float
    samples: int
    n: int
    N: int
    convergence_threshold: float
    steady_window: tuple[float, float]
    agents: list[AgentMetrics]
    edges: list[EdgeMetrics]
    totals: Totals
    wall_seconds: float
    engine: str = "simulate"
    kalman: KalmanMetrics | None = None
    references: list[KalmanMetrics] = field(default_factory=list)
    extra: dict[str, Any] = field(default_factory=dict)

    def agent(self, i: int) -> AgentMetrics:
        return self.agents[i - 1]

    def to_dict(self) -> dict[str, Any]:
        """The metrics.json document."""
        out: dict[str, Any] = {
            "scenario": self.scenario,
            "engine": self.engine,
            "method": self.method,
            "fixed_time": self.fixed_time,
            "t_delta": self.t_delta,
            "tau_bar": self.tau_bar,
            "dt": self.dt,
            "duration": self.duration,
            "samples": self.samples,
            "n": self.n,
            "N": self.N,
            "convergence_threshold": self.convergence_threshold,
            "steady_window": list(self.steady_window),
            "agents": [a.to_dict() for a in self.agents],
            "edges": [e.to_dict() for e in self.edges],
            "totals": asdict(self.totals),
            "wall_seconds": self.wall_seconds,
        }
        if self.kalman is not None:
            out["kalman"] = self.kalman.to_dict()
        if self.references:
            out["references"] = [k.to_dict() for k in self.references]
        out.update(self.extra)
        return out

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> RunMetrics:
        """Inverse of :meth:`to_dict` (a metrics.json read back; the Kalman estimates are not
        in the file, so ``kalman.xhat`` is empty)."""
        K, dur = int(d["samples"]), float(d["duration"])
        edges = [EdgeMetrics.from_dict(e, K, dur) for e in d["edges"]]
        kal = d.get("kalman")
        km = None if kal is None else KalmanMetrics.from_dict(kal, int(d["n"]))
        others = [KalmanMetrics.from_dict(r, int(d["n"])) for r in d.get("references", [])]
        known = set(cls.__dataclass_fields__) - {"extra"}
        return cls(
            scenario=d["scenario"],
            method=d["method"],
            fixed_time=float(d["fixed_time"]),
            t_delta=float(d["t_delta"]),
            tau_bar=float(d["tau_bar"]),
            dt=float(d["dt"]),
            duration=dur,
            samples=K,
            n=int(d["n"]),
            N=int(d["N"]),
            convergence_threshold=float(d["convergence_threshold"]),
            steady_window=(float(d["steady_window"][0]), float(d["steady_window"][1])),
            agents=[AgentMetrics.from_dict(a) for a in d["agents"]],
            edges=edges,
            totals=Totals.of(edges),
            wall_seconds=float(d["wall_seconds"]),
            engine=d.get("engine", "simulate"),
            kalman=km,
            references=others,
            extra={k: v for k, v in d.items() if k not in known},
        )

    def __repr__(self) -> str:
        worst_max = _worst(a.accuracy.max_error_after_fixed_time for a in self.agents)
        worst_rms = _worst(a.accuracy.rms_steady for a in self.agents)
        a, b = self.steady_window
        return (
            f"RunMetrics({self.scenario.get('name', '?')}, {self.method}, N = {self.N}, "
            f"n = {self.n}, {self.samples} samples; worst agent: max error after "
            f"t_delta + tau_bar = {self.fixed_time:g} s {_num(worst_max)}, steady-state RMS "
            f"over [{a:g}, {b:g}) s {_num(worst_rms)}; "
            f"{self.totals.floats_per_sending_sample:g} floats per sending sample)"
        )

    def _repr_html_(self) -> str:
        a, b = self.steady_window
        rows = [_agent_row(m) for m in self.agents]
        if self.kalman is not None:
            k = self.kalman.accuracy
            rows.append(
                [
                    f"centralised Kalman ({self.kalman.model})",
                    _num(k.max_error_after_fixed_time),
                    _num(k.convergence_time, "s"),
                    _num(k.rms_steady),
                    "-",
                    "-",
                ]
            )
        caption = (
            f"{self.scenario.get('name', '?')}, {self.method}: N = {self.N}, n = {self.n}, "
            f"{self.samples} samples of {self.dt:g} s; fixed time {self.fixed_time:g} s; "
            f"steady-state window [{a:g}, {b:g}) s; "
            f"{self.totals.floats_per_sending_sample:g} floats per sending sample"
        )
        return _html_table(_AGENT_COLUMNS, rows, caption)


def _rms(v: Array) -> float:
    with np.errstate(over="ignore"):  # a diverged estimate's rms is inf, not a crash
        return float(np.sqrt(np.mean(v**2)))


def kalman_run(sc: Scenario) -> tuple[Array, Array, dict[str, float]]:
    """``(X, x_kalman, params)``: ``sc``'s plant trajectory and :func:`kalman_reference` on
    the outputs its sensors record of it."""
    X = sc.plant().trajectory(sc.K)
    xk, params = kalman_reference(sc, X, sc.sensors().record(X))
    return X, xk, params


def _r(sc: Scenario) -> float | None:
    r = sc.system.baselines.get("kalman", {}).get("r")
    return None if r is None else float(r)


def kalman_reference(sc: Scenario, X: Array, Y: list[Array]) -> tuple[Array, dict[str, float]]:
    """The model-matched centralised Kalman filter on all outputs, no delay
    (:func:`fdo.study.reference.model_matched`): estimates and parameters."""
    m = refs.model_matched(
        sc.system.A,
        np.vstack(sc.system.C),
        sc.system.dt,
        sc.process_noise,
        sc.output_noise.bound,
        refs.P0,
    )
    r = _r(sc)
    if r is not None:
        m = dataclasses.replace(m, R=max(r, refs.R_FLOOR) * np.eye(m.R.shape[0]))
    xk = kalman_filter(m, np.hstack(Y)).xhat
    return xk, {"r": float(m.R[0, 0]), "p0": refs.P0}


def reference_set(
    sc: Scenario, X: Array, Y: list[Array], window: slice
) -> dict[str, tuple[Array, dict[str, float]]]:
    """Every centralised reference of :mod:`fdo.study.reference` in one pass, by label: the
    model-matched filter, the random-walk filter with ``q`` tuned on ``window`` (oracle),
    and the white-noise-model filter (``[baselines.kalman]``'s ``q`` is its own; its ``r``
    every filter's). A noise-free scenario gets the model-matched filter alone: the others
    measure what a wrong noise model costs, of which such a run has nothing to show, at the
    price of a dozen more filters over the run."""
    if not sc.noisy:
        return {refs.MODEL_MATCHED: kalman_reference(sc, X, Y)}
    kal = sc.system.baselines.get("kalman", {})
    q = kal.get("q")
    got = refs.references(
        sc.system.A,
        np.vstack(sc.system.C),
        sc.system.dt,
        sc.process_noise,
        sc.output_noise.bound,
        np.hstack(Y)[None],
        X[None],
        [window],
        q_white=None if q is None else float(q),
        r=_r(sc),
    )
    return {label: (v[0][0][0], v[0][1]) for label, v in got.items()}


def _first_samples(run: RunRecord) -> dict[tuple[int, int], int]:
    """The first sample index each edge carried a message for (from the netem log)."""
    out: dict[tuple[int, int], int] = {}
    for src, dst, k, _delay, _lost in run.netem.rows:
        if k < out.get((src, dst), k + 1):
            out[(src, dst)] = k
    return out


def evaluate(
    sc: Scenario,
    run: RunRecord,
    kalman: bool = True,
    reference: tuple[Array, dict[str, float]] | None = None,
    steady: tuple[float, float] | None = None,
) -> RunMetrics:
    """The metrics of one run.

    Parameters
    ----------
    sc
        The scenario the run was made from.
    run
        The run's record (either engine).
    kalman
        Also evaluate the centralised references (need the outputs ``run.y``): the
        model-matched filter as ``kalman``, the random-walk (``q`` tuned on the steady
        window) and white-noise-model filters as ``references``.
    reference
        The model-matched reference ``(x_hat, params)`` when the caller has it already (then
        the other two are the caller's to evaluate).
    steady
        The steady-state window ``[t_a, t_b)`` in seconds; default: the last half of the run.
    """
    t, x = run.t, run.x
    K = t.size
    k_fixed = round(
        sc.fixed_time / sc.system.dt
    )  # t_delta + tau_bar (+ (m - 1) dt at a reduced rate)
    thr = CONVERGED * float(np.max(np.linalg.norm(x, axis=1)))
    if steady is None:
        win = slice(K // 2, K)
    else:
        win = slice(round(steady[0] / sc.system.dt), min(K, round(steady[1] / sc.system.dt)))
    window = (float(win.start * sc.system.dt), float(win.stop * sc.system.dt))
    agents = [
        AgentMetrics(rec, Accuracy.of(run.xhat[i], x, t, k_fixed, thr, win))
        for i, rec in enumerate(run.agents)
    ]
    extra: dict[str, Any] = {"core": _core(run)}
    if run.faults:
        faults, after = fault_metrics(run, thr)
        extra["faults"] = faults
        agents = [AgentMetrics(a.record, a.accuracy, after.get(a.id), faulted=True) for a in agents]
    first = _first_samples(run)
    edges = [
        EdgeMetrics.of(e, c, K, sc.duration, first.get(e)) for e, c in sorted(run.edges.items())
    ]
    km = None
    others: list[KalmanMetrics] = []
    if kalman and (run.y or reference is not None):
        try:
            got = (
                {refs.MODEL_MATCHED: reference}
                if reference is not None
                else reference_set(sc, x, run.y, win)
            )
            ms = [
                KalmanMetrics(label, p, Accuracy.of(xk, x, t, k_fixed, thr, win), xk)
                for label, (xk, p) in got.items()
            ]
            km, others = ms[0], ms[1:]
        except (ValueError, np.linalg.LinAlgError) as e:  # a singular innovation covariance
            extra["kalman_unavailable"] = str(e).split(";")[0]
    return RunMetrics(
        scenario={"name": sc.name, "hash": sc.hash, "path": str(sc.path)},
        method=run.method,
        fixed_time=sc.fixed_time,
        t_delta=sc.system.t_delta,
        tau_bar=sc.system.tau_bar,
        dt=sc.system.dt,
        duration=sc.duration,
        samples=K,
        n=sc.system.n,
        N=sc.system.N,
        convergence_threshold=thr,
        steady_window=window,
        agents=agents,
        edges=edges,
        totals=Totals.of(edges),
        wall_seconds=run.wall_seconds,
        kalman=km,
        references=others,
        extra=extra,
    )


def _core(run: RunRecord) -> str:
    """Which per-sample modules ran (:mod:`fdo.compiled`): the agents' own word in a swarm,
    this process's in process; ``"mixed"`` when the agents differ."""
    from fdo import compiled

    cores = {a.process.core for a in run.agents if a.process is not None}
    if not cores:
        return compiled.core()
    return cores.pop() if len(cores) == 1 else "mixed"


def fault_metrics(run: RunRecord, thr: float) -> tuple[list[dict[str, Any]], dict[int, float]]:
    """metrics.json's ``faults`` and each agent's ``max_error_after_recovery``.

    A fault's ``recovered_at`` is the first ``t_k >= at`` from which every survivor's error
    (``survivors``: alive after it and able to complete the state) stays below the
    convergence threshold ``thr`` until the next fault (or the end of the run); ``None`` if
    that never holds (a noisy run is never exact: read ``max_error_after_recovery``), and for
    a fault at or after the last sample (a wall-clock run behind real time sees losses past
    its end: nothing is left to recover in).
    ``max_error_after_recovery`` of an agent that runs at the end is ``max e_k`` from the last
    agent fault's ``recovered_at`` on (its ``replanned_at`` if it never recovers).
    """
    e = error_norms(run.xhat, run.x)
    t = run.t
    K = t.size
    dt = float(t[1] - t[0]) if K > 1 else 1.0
    ks = [round(ev.at / dt) for ev in run.faults]
    out: list[dict[str, Any]] = []
    settle: int | None = None
    for n, ev in enumerate(run.faults):
        d = ev.to_dict()
        d.pop("k_view", None)
        k0 = ks[n]
        k1 = min(next((k for k in ks[n + 1 :] if k > k0), K), K)
        rec: float | None = None
        surv = [i - 1 for i in ev.survivors]
        if surv and k1 > k0:
            ok = np.where(np.isnan(e[surv, k0:k1]), False, e[surv, k0:k1] < thr).all(axis=0)
            bad = np.flatnonzero(~ok)
            if bad.size == 0:
                rec = float(t[k0])
            elif bad[-1] < k1 - k0 - 1:
                rec = float(t[k0 + bad[-1] + 1])
        d["recovered_at"] = rec
        out.append(d)
        if surv and k0 < K:  # a fault past the end leaves the last recovery as it was
            when = rec if rec is not None else ev.replanned_at
            settle = round(when / dt) if when is not None else None
    after: dict[int, float] = {}
    if settle is not None:
        for i in range(e.shape[0]):
            tail = e[i, settle:]
            if tail.size and not np.isnan(tail[-1]):
                after[i + 1] = float(np.nanmax(tail))
    return out, after


#: The columns of a notebook's table of agents (:meth:`RunMetrics._repr_html_`).
_AGENT_COLUMNS = (
    "agent",
    "max error after fixed time",
    "convergence time",
    "steady-state RMS",
    "messages received",
    "bad messages",
)


def _num(v: float | None, unit: str = "") -> str:
    if v is None:
        return "none"
    return f"{v:.3g}{' ' + unit if unit else ''}"


def _worst(values: Any) -> float | None:
    # "none" where any agent has no value: a missing estimate is the worst case
    vs = list(values)
    return None if not vs or any(v is None for v in vs) else max(vs)


def _agent_row(m: AgentMetrics) -> list[str]:
    a = m.accuracy
    return [
        str(m.id),
        _num(a.max_error_after_fixed_time),
        _num(a.convergence_time, "s"),
        _num(a.rms_steady),
        str(m.record.messages_received),
        str(m.record.bad_messages),
    ]


def _html_table(columns: tuple[str, ...], rows: list[list[str]], caption: str = "") -> str:
    """A plain HTML table (a notebook renders it; every cell escaped)."""
    from html import escape

    head = "".join(f"<th>{escape(c)}</th>" for c in columns)
    body = "".join("<tr>" + "".join(f"<td>{escape(c)}</td>" for c in row) + "</tr>" for row in rows)
    cap = f"<caption>{escape(caption)}</caption>" if caption else ""
    return f"<table>{cap}<thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"
