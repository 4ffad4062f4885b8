"""The rate study: payload bytes against steady-state accuracy when rows go out less often.

The kernel method runs on the noisy case (the scenario's noise, or the paper's; at least
:data:`~fdo.study.compare.NOISY_DURATION` s, RMS over the last half: [10, 20] s) once per
setting: ``send_every = m`` for every ``m`` of :data:`PERIODS`, and the event trigger
(:mod:`fdo.agent.rate`) for every threshold of :data:`THRESHOLDS`. Every setting sees the same
plant trajectory and noise (the rate changes what is sent, never the plant), so the Kalman
reference is computed once. Each setting is written as ``out/rates/<key>/scenario.toml`` and
run by the comparison's :class:`~fdo.study.engines.Engine` (in process or as a swarm).
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from fdo.config.scenario import Scenario, load_scenario
from fdo.config.tomlwrite import dumps
from fdo.study.compare import NOISY_DURATION, PAPER_NOISE, in_process, measure
from fdo.study.engines import Engine
from fdo.study.metrics import kalman_run

__all__ = [
    "HEARTBEAT",
    "PERIODS",
    "THRESHOLDS",
    "RateRow",
    "RateStudy",
    "rate_settings",
    "run_rates",
]

#: The periods ``m`` of the study.
PERIODS = (1, 2, 5, 10, 20, 50)
#: Event-trigger thresholds ``theta`` on the rows' drift: absolute values, then relative ones
#: (to ``|z*_j(t)|_inf``), marked ``r``.
THRESHOLDS: tuple[tuple[float, bool], ...] = (
    (0.01, False),
    (0.1, False),
    (1.0, False),
    (0.01, True),
    (0.1, True),
)
#: The event trigger's heartbeat in the study (samples; at most MAX_HEARTBEAT).
HEARTBEAT = 100


@dataclass(frozen=True)
class RateRow:
    """One setting's result: what it sent and how accurate it was in steady state."""

    key: str
    label: str
    rate: dict[str, Any]
    payload_bytes: int
    messages: int
    floats: int
    samples: int
    rms: list[float]  # per agent, over the steady-state window
    max_error_after_fixed_time: float
    fixed_time: float

    @property
    def event(self) -> bool:
        """An event-triggered setting."""
        return self.rate.get("trigger") == "event"

    @property
    def short(self) -> str:
        """A label for the figure: ``m=10``, or ``theta=0.1`` (``r``: relative)."""
        if not self.event:
            return f"m={self.rate.get('send_every', 1)}"
        return f"θ={self.rate['threshold']:g}{'r' if self.rate.get('relative') else ''}"

    @property
    def rms_worst(self) -> float:
        """The worst agent's steady-state RMS."""
        return max(self.rms)

    @property
    def floats_per_sample(self) -> float:
        """Floats over every edge per sample of the run (the real average)."""
        return self.floats / self.samples


@dataclass
class RateStudy:
    """Every setting of the study on one noisy case."""

    title: str
    duration: float
    window: tuple[float, float]
    rows: list[RateRow] = field(default_factory=list)

    @property
    def base(self) -> RateRow:
        """The paper's setting (every sample), what the ratios refer to."""
        return next(r for r in self.rows if r.key == "m1")

    def best(self, bytes_factor: float = 10.0, rms_factor: float = 1.5) -> RateRow | None:
        """The setting with the fewest bytes among those within ``rms_factor`` of the base's
        RMS, if it sends at least ``bytes_factor`` times fewer bytes than the base."""
        b = self.base
        ok = [r for r in self.rows if r.rms_worst <= rms_factor * b.rms_worst]
        r = min(ok, key=lambda r: r.payload_bytes, default=None)
        if r is None or r.payload_bytes * bytes_factor > b.payload_bytes:
            return None
        return r

    def to_dict(self) -> dict[str, Any]:
        """For bandwidth.json: the window and every row with its ratios to the base."""
        b = self.base
        return {
            "title": self.title,
            "duration": self.duration,
            "window": list(self.window),
            "rows": [
                {
                    **asdict(r),
                    "rms_worst": r.rms_worst,
                    "floats_per_sample": r.floats_per_sample,
                    "bytes_ratio": b.payload_bytes / r.payload_bytes if r.payload_bytes else None,
                    "rms_ratio": r.rms_worst / b.rms_worst,
                }
                for r in self.rows
            ],
        }


def rate_settings(
    periods: Sequence[int] = PERIODS,
    thresholds: Sequence[tuple[float, bool]] = THRESHOLDS,
    heartbeat: int = HEARTBEAT,
) -> list[tuple[str, str, dict[str, Any]]]:
    """``(key, label, [rate] table)`` of every setting, periodic ones first."""
    out: list[tuple[str, str, dict[str, Any]]] = [
        (f"m{m}", f"send_every = {m}", {"send_every": m}) for m in periods
    ]
    for thr, rel in thresholds:
        tag = f"{thr:g}{'r' if rel else ''}"
        kind = "relative" if rel else "absolute"
        out.append(
            (
                f"event-{tag}",
                f"event, {kind} theta = {thr:g}, H = {heartbeat}",
                {"trigger": "event", "threshold": thr, "relative": rel, "heartbeat": heartbeat},
            )
        )
    return out


def _case(sc: Scenario, out: Path, key: str, rate: dict[str, Any], duration: float) -> Scenario:
    doc = copy.deepcopy(sc.doc)
    doc.pop("rate", None)
    for ag in doc.get("agent", []):
        ag.pop("send_every", None)
    doc["noise"] = copy.deepcopy(sc.doc["noise"]) if sc.noisy else copy.deepcopy(PAPER_NOISE)
    doc["plant"]["duration"] = max(sc.duration, duration)
    if rate != {"send_every": 1}:
        doc["rate"] = rate
    doc["name"] = f"{sc.name}-rate-{key}"
    d = out / "rates" / key
    d.mkdir(parents=True, exist_ok=True)
    path = d / "scenario.toml"
    path.write_text(dumps(doc))
    return load_scenario(path)


def run_rates(
    sc: Scenario,
    out: Path,
    engine: Engine = in_process,
    duration: float = NOISY_DURATION,
    settings: list[tuple[str, str, dict[str, Any]]] | None = None,
    progress: Callable[[str], None] | None = None,
) -> RateStudy:
    """Run the kernel method at every rate setting on the noisy case of ``sc``.

    Parameters
    ----------
    sc : the scenario (its noise, or the paper's when it has none).
    out : the comparison's directory; runs go to ``out/rates/<key>/kernel``.
    engine : the comparison engine (in process, or a swarm).
    duration : the least duration (s); the steady-state window is the run's last half.
    settings : :func:`rate_settings` by default (``m1`` must be among them).
    progress : called with the setting's key before each run.

    Returns
    -------
    The :class:`RateStudy`, rows in the order of ``settings``.
    """
    settings = settings if settings is not None else rate_settings()
    cases = [
        (key, label, rate, _case(sc, out, key, rate, duration)) for key, label, rate in settings
    ]
    first = cases[0][3]
    _, xk, cov = kalman_run(first)
    reference = (xk, cov)
    study = RateStudy(
        f"delayed (tau_bar = {first.system.tau_bar:g} s) and noisy", first.duration, (0.0, 0.0)
    )
    for key, label, rate, csc in cases:
        if progress is not None:
            progress(f"rates: {label}")
        m, _ = measure(engine, csc, "kernel", out / "rates" / key / "kernel", reference)
        study.window = m.steady_window
        tot = m.totals
        study.rows.append(
            RateRow(
                key,
                label,
                rate,
                tot.payload_bytes,
                tot.messages,
                tot.floats,
                m.samples,
                [float(a.accuracy.rms_steady or float("nan")) for a in m.agents],
                max(float(a.accuracy.max_error_after_fixed_time or 0.0) for a in m.agents),
                m.fixed_time,
            )
        )
    return study


def rate_table(study: RateStudy) -> list[str]:
    """The study as a markdown table, ratios against sending every sample."""
    b = study.base
    lines = [
        "| setting | payload bytes | fewer bytes than m = 1 | messages | floats per sample "
        "| worst agent's RMS | RMS / m = 1 | fixed-time bound (s) |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in study.rows:
        fewer = b.payload_bytes / r.payload_bytes if r.payload_bytes else float("inf")
        lines.append(
            f"| {r.label} | {r.payload_bytes} | {fewer:.1f}x | {r.messages} | "
            f"{r.floats_per_sample:.3g} | {r.rms_worst:.3e} | {r.rms_worst / b.rms_worst:.2f}x | "
            f"{r.fixed_time:g} |"
        )
    return lines
