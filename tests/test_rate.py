"""Reduced-rate (``send_every = m``) and event-triggered sending.

Without noise the received rows predicted forward by ``e^{A (t - s)}`` are exact, so every
estimate must be exact after the fixed time ``t_delta + tau_bar + (m - 1) dt`` -- here even
from ``t_delta + tau_bar``, as the grid starts at ``t_delta`` -- and cannot be before the
first rows of ``t_delta`` have crossed the delay. The traffic is derived independently from
the delivery trees; the swarm must agree with the in-process engine bit for bit.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy.linalg import expm

from fdo.agent.rate import RatePolicy, Trigger
from fdo.config.design import design
from fdo.config.scenario import Scenario, load_scenario
from fdo.engine.inprocess import run_scenario
from fdo.engine.record import RunRecord
from fdo.errors import InputError
from fdo.net.launcher import SwarmOptions, swarm_up
from fdo.topology.observability import canonical_channel
from tests.helpers import run_fdo, short_file, variant_file

EVENT = {"trigger": "event", "threshold": 1e-6, "heartbeat": 40}


def _err(run: RunRecord) -> np.ndarray:
    return np.asarray(np.linalg.norm(run.xhat - run.x[None], axis=-1))


def _dir(tmp: Path, name: str) -> Path:
    d = tmp / name
    d.mkdir(exist_ok=True)
    return d


def _rate(tmp: Path, name: str, duration: float, rate: dict[str, Any]) -> Scenario:
    return short_file(tmp, name, duration, {"rate": rate})


def test_send_every_10_is_exact_after_the_fixed_time_and_sends_every_tenth_sample(
    tmp_path: Path,
) -> None:
    sc = _rate(tmp_path, "paper", 1.6, {"send_every": 10})
    assert sc.fixed_time == pytest.approx(1.0 + 0.27 + 9 * 0.001)
    run = run_scenario(sc)
    e = _err(run)
    k_first = sc.system.k_delta + sc.system.D  # the rows of t_delta arrive after the 0.27 s delay
    # Every agent here needs its CN members' rows: nothing to estimate before they arrive.
    assert np.isnan(e[:, :k_first]).all()
    scale = float(np.abs(run.x).max())
    assert float(np.nanmax(e[:, round(sc.fixed_time / sc.system.dt) :])) < 1e-8 * scale
    assert float(np.nanmax(e[:, k_first:])) < 1e-8 * scale  # and already from t_delta + tau_bar
    # Each origin sends the samples k_delta, k_delta + 10, ...; a relay forwards them 270
    # samples later (the constant delay). Floats per edge follow from the trees alone.
    plan, K = design(sc), sc.K
    for (u, v), c in run.edges.items():
        want = 0
        for tree in plan.trees.values():
            if (u, v) not in tree.rows:
                continue
            lag = (len(tree.path(u)) - 1) * sc.system.D  # hops before u, 0.27 s each
            sends = [s for s in range(sc.system.k_delta, K, 10) if s + lag < K]
            want += len(tree.rows[(u, v)]) * len(sends)
        assert c.floats == want, (u, v)
    m1 = run_scenario(short_file(_dir(tmp_path, "m1"), "paper", 1.6))
    tot = sum(c.floats for c in run.edges.values())
    assert tot * 10 == pytest.approx(sum(c.floats for c in m1.edges.values()), rel=0.02)


def test_event_trigger_sends_heartbeats_only_without_noise_and_stays_exact(
    tmp_path: Path,
) -> None:
    sc = _rate(tmp_path, "ring-multihop", 1.6, EVENT)
    run = run_scenario(sc)
    ref = run_scenario(short_file(_dir(tmp_path, "m1"), "ring-multihop", 1.6))
    e = _err(run)
    scale = float(np.abs(run.x).max())
    assert float(np.nanmax(e[:, round(sc.fixed_time / sc.system.dt) :])) < 1e-8 * scale
    # Same estimates as sending every sample, to rounding: the prediction is exact.
    k0 = sc.system.k_delta + sc.system.D
    assert np.allclose(run.xhat[:, k0:], ref.xhat[:, k0:], atol=1e-8 * scale)
    msgs = sum(c.messages for c in run.edges.values())
    floats = sum(c.floats for c in run.edges.values())
    nbytes = sum(c.payload_bytes for c in run.edges.values())
    assert msgs < sum(c.messages for c in ref.edges.values()) / 10
    assert nbytes < sum(c.payload_bytes for c in ref.edges.values()) / 10
    # Rows of the heartbeats only: ceil((K - k_delta) / H) sends per origin at most.
    sends = -(-(sc.K - sc.system.k_delta) // 40)
    assert floats <= sends * sum(len(r) for t in design(sc).trees.values() for r in t.rows.values())
    assert floats > 0


@pytest.mark.parametrize(
    ("name", "H", "loss"), [("paper-delay-free", 7, 0.0), ("ring-multihop", 13, 0.3)]
)
def test_event_links_carry_a_watermark_every_heartbeat_and_never_deadlock(
    tmp_path: Path, name: str, H: int, loss: float
) -> None:
    """Zero-delay cycles (the delay-free paper graph) and lost bundles: every step runs (the
    engine raises if one cannot), every link of event rows carries a bundle at each sample
    ``0 mod H`` from ``k_delta`` on and at the last one, and the estimates stay exact."""
    extra: dict[str, Any] = {"rate": {**EVENT, "heartbeat": H}, "network": {"loss": loss}}
    sc = short_file(tmp_path, name, 1.3, extra)
    run = run_scenario(sc)
    sent: dict[tuple[int, int], set[int]] = {}
    for src, dst, a, _, _ in run.netem.rows:
        sent.setdefault((src, dst), set()).add(a)
    grid = {a for a in range(sc.system.k_delta, sc.K) if a % H == 0} | {sc.K - 1}
    used = {e for t in design(sc).trees.values() for e in t.rows}
    assert used and all(grid <= sent[e] for e in used)
    assert (sum(c.lost for c in run.edges.values()) > 0) == (loss > 0)
    scale = float(np.abs(run.x).max())
    assert float(np.nanmax(_err(run)[:, round(sc.fixed_time / sc.system.dt) :])) < 1e-8 * scale


def test_event_trigger_fires_on_drift() -> None:
    """The rule itself: a channel of order 2 evolving freely is never re-sent before the
    heartbeat; a kick of 1e-3 in its state is, at the sample it happens."""
    A = np.array([[0.0, 1.0], [-4.0, -0.2]])
    ch = canonical_channel(A, np.array([1.0, 0.0]), 0)
    dt, H = 0.01, 30
    pol = RatePolicy(1, "event", 1e-4, False, H)
    trig = Trigger(pol, 0, [ch.A_z], np.array([0, 1]), dt)
    x = np.array([1.0, 0.0])
    step = expm(A * dt)
    sent = []
    for k in range(100):
        if k == 47:
            x = x + np.array([0.0, 1e-3])
        sent.append(trig.due(k, ch.T_alpha @ x))
        x = step @ x
    assert [k for k, s in enumerate(sent) if s] == [0, 30, 47, 77]
    rel = Trigger(RatePolicy(1, "event", 0.5, True, H), 0, [ch.A_z], np.array([0]), dt)
    assert rel.due(0, np.array([1.0, 0.0]))
    assert not rel.due(1, expm(ch.A_z * dt) @ np.array([1.0, 0.0]) + 0.4)
    assert rel.due(2, np.array([10.0, 0.0]))


def test_noise_makes_the_trigger_send_more_than_heartbeats(tmp_path: Path) -> None:
    quiet = _rate(_dir(tmp_path, "a"), "paper-noisy", 1.3, {**EVENT, "threshold": 1e9})
    busy = _rate(_dir(tmp_path, "b"), "paper-noisy", 1.3, {**EVENT, "threshold": 1e-3})
    mq = sum(c.messages for c in run_scenario(quiet).edges.values())
    mb = sum(c.messages for c in run_scenario(busy).edges.values())
    assert mq < mb


def test_plan_reports_the_average_floats_and_the_longer_fixed_time(tmp_path: Path) -> None:
    extra = {"rate": {"send_every": 2}, "agent": []}
    p = variant_file(tmp_path, "paper", 1.5, extra)
    text = p.read_text().replace("[[agent]]", "[[agent]]\nsend_every = 5", 1)  # agent 1
    p.write_text(text)
    r = run_fdo("plan", str(p), "--json")
    assert r.returncode == 0, r.stderr
    import json

    d = json.loads(r.stdout)
    assert d["fixed_time"] == pytest.approx(1.0 + 0.27 + 4 * 0.001)
    assert [a["send_every"] for a in d["rate"]["agents"]] == [5, 2, 2, 2]
    # Every flow of the paper's plan is one hop and no two share an edge (shared = unicast),
    # so the average is each flow's rows over its origin's period.
    flows = d["flows"]
    assert d["totals"]["unicast_floats_per_sample"] == d["totals"]["proposed_floats_per_sample"]
    want = sum(
        len(f["rows"]) * (len(f["route"]) - 1) / (5 if f["origin"] == 1 else 2) for f in flows
    )
    assert d["rate"]["floats_per_sample"] == pytest.approx(want)
    assert want < d["totals"]["proposed_floats_per_sample"] / 2


@pytest.mark.parametrize(
    ("rate", "field"),
    [
        ({"send_every": 0}, "rate.send_every"),
        ({"trigger": "sometimes"}, "rate.trigger"),
        ({"trigger": "event", "heartbeat": 500}, "rate.heartbeat"),
        ({"threshold": -1.0}, "rate.threshold"),
        ({"send_evry": 2}, "rate.send_evry"),
        ({"send_every": 2.5}, "rate.send_every"),
    ],
)
def test_bad_rate_options_name_the_field(tmp_path: Path, rate: dict[str, Any], field: str) -> None:
    p = variant_file(tmp_path, "paper", 1.5, {"rate": rate})
    with pytest.raises(InputError) as e:
        load_scenario(p)
    assert e.value.field == field


def test_a_bad_rate_option_is_one_line_and_exit_2(tmp_path: Path) -> None:
    p = variant_file(tmp_path, "paper", 1.5, {"rate": {"send_every": 0}})
    r = run_fdo("plan", str(p))
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("fdo: error:") and "rate.send_every" in lines[0]


@pytest.mark.slow
@pytest.mark.parametrize("rate", [{"send_every": 10}, EVENT], ids=["m10", "event"])
def test_virtual_swarm_is_bit_identical_to_simulate_at_a_reduced_rate(
    tmp_path: Path, rate: dict[str, Any]
) -> None:
    sc = _rate(tmp_path, "ring-multihop", 1.5, rate)
    m = swarm_up(sc, tmp_path / "run", SwarmOptions(figures=False)).to_dict()
    ref = run_scenario(sc)
    tr = np.load(tmp_path / "run" / "trace.npz")
    assert np.array_equal(tr["xhat"].view(np.uint64), ref.xhat.view(np.uint64))
    got = {
        (e["src"], e["dst"]): (e["messages"], e["floats"], e["payload_bytes"]) for e in m["edges"]
    }
    want = {e: (c.messages, c.floats, c.payload_bytes) for e, c in ref.edges.items()}
    assert got == want
    assert sum(a["relayed"] for a in m["agents"]) > 0  # multi-hop: relays at work


def test_rate_study_reports_bytes_against_rms_with_table_and_figure(tmp_path: Path) -> None:
    from fdo.study.compare import run_variant
    from fdo.study.rates import rate_settings, run_rates
    from fdo.study.report import write_report

    sc = short_file(tmp_path, "paper-noisy", 2.6)  # the last half starts after the fixed time
    settings = rate_settings((1, 10), ((0.01, True),))
    study = run_rates(sc, tmp_path / "out", duration=2.6, settings=settings)
    assert [r.key for r in study.rows] == ["m1", "m10", "event-0.01r"]
    assert study.window == pytest.approx((1.3, 2.601))  # the last half: samples K // 2 .. K - 1
    m1, m10, ev = study.rows
    # Ten times fewer bundles of the same shape: ten times fewer bytes, to the sample at the
    # grid's ends (the sequence numbers' msgpack width aside).
    assert m10.messages * 10 == pytest.approx(m1.messages, rel=0.02)
    assert m10.payload_bytes * 10 == pytest.approx(m1.payload_bytes, rel=0.03)
    assert ev.messages < m1.messages
    assert all(np.isfinite(r.rms).all() for r in study.rows)
    assert m10.fixed_time == pytest.approx(sc.system.t_delta + sc.system.tau_bar + 9 * sc.system.dt)
    v = run_variant("scenario", sc.name, sc, ["kernel"], tmp_path / "out")
    doc = write_report(tmp_path / "out", [v], False, study)
    text = (tmp_path / "out" / "report.md").read_text()
    assert "## Bandwidth against accuracy" in text and "| send_every = 10 |" in text
    assert (tmp_path / "out" / "fig_rates.png").stat().st_size > 1000
    assert [r["key"] for r in doc["rates"]["rows"]] == ["m1", "m10", "event-0.01r"]
    assert doc["rates"]["rows"][1]["bytes_ratio"] == pytest.approx(10, rel=0.03)


def test_compare_has_the_rates_option() -> None:
    from tests.helpers import parse_fdo

    ctx = parse_fdo(["compare", "x.toml", "--out", "o", "--rates"])
    assert ctx.params["rates"] is True
    assert parse_fdo(["compare", "x.toml", "--out", "o"]).params["rates"] is False
