"""Fresh and fused reconstructions stay exact; the noise map predicts the noise.

Run with ``-s`` to see the numbers. The expected RMS is computed without any seed from the
exact linear noise map (agent/noise_map.py) and checked against Monte Carlo runs of the real
in-process engine over several noise seeds.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from scipy.linalg import block_diag, expm

from fdo.config.design import design, method_for
from fdo.config.noise import expected_noise_rms, steady_z_cov, z_cov
from fdo.config.scenario import OutputNoise, ProcessNoise, Scenario, load_scenario
from fdo.config.tuning import tune
from fdo.engine.inprocess import run_scenario
from fdo.topology import Plan, read_plan
from fdo.topology.fuse import MIN_GAIN, weight_schedule
from tests.helpers import EXAMPLES, example, run_fdo

ALL = sorted(p.stem for p in EXAMPLES.glob("*.toml"))
#: Fused plans: every example but those with a fault schedule (re-planning designs minimal
#: plans, so a fused plan with [[fault]] is refused: tests/test_fault_errors.py).
FUSABLE = [n for n in ALL if "[[fault]]" not in example(n).read_text()]
#: Monte Carlo seeds (each a 20 s run; the window [10, 20] s holds ~10 correlation times).
SEEDS = [11, 12, 13, 14]


def _clean(sc: Scenario) -> Scenario:
    return dataclasses.replace(sc, output_noise=OutputNoise(), process_noise=ProcessNoise())


@pytest.mark.parametrize(
    ("name", "reconstruction"),
    [(n, "fresh") for n in FUSABLE] + [("paper", "fixed-lag"), ("paper-noisy-tuned", "fixed-lag")],
)
def test_fused_plans_are_exact_without_noise(name: str, reconstruction: str) -> None:
    """Weighted least squares over extra rows: exact after t_delta + tau_bar (3 s runs)."""
    sc = load_scenario(example(name))
    sc = dataclasses.replace(
        (sc_ := _clean(sc)),
        duration=3.0,
        fuse=True,
        system=dataclasses.replace(sc_.system, reconstruction=reconstruction),
    )
    plan = design(sc)
    assert plan.fuse and all(a.M.shape[0] >= sc.system.n for a in plan.agents)
    run = run_scenario(sc, "kernel")
    k_fixed = sc.system.k_delta + sc.system.D
    err = np.linalg.norm(run.xhat[:, k_fixed:] - run.x[None, k_fixed:], axis=2)
    assert not np.isnan(err).any()
    print(f"\n{name} ({reconstruction}, fused): {err.max():.2e}")
    assert err.max() <= 1e-6


def _greedy_by_brute_force(sc: Scenario, minimal: Plan) -> dict[int, dict[int, tuple[int, ...]]]:
    """The rows fuse_plan's rule takes, derived without it, for a one-hop ``tau_bar``.

    The rule (topology/fuse.py): from the minimal rows, add the one row whose set has the
    least ``f = tr(E (M^T W M)^{-1} E^T)`` (``W`` the inverse block-diagonal covariance), as
    long as it cuts ``sqrt f`` by ``MIN_GAIN``. Candidates are the rows of the agents whose
    route arrives within ``tau_bar``: with a constant delay of ``tau_bar`` per edge, the
    in-neighbours. ``f`` is formed here from the stacked matrices, and every set one row
    larger is tried.
    """
    adj = sc.system.adjacency
    lag = expm(sc.system.A * sc.system.tau_bar)
    B = np.linalg.inv(lag) if sc.system.reconstruction == "fresh" else np.eye(sc.system.n)
    E = np.eye(sc.system.n) if sc.system.reconstruction == "fresh" else lag
    T = {ap.id: ap.T_alpha for ap in minimal.agents}
    Sigma = steady_z_cov(sc, minimal)

    def f(i: int, rows: dict[int, tuple[int, ...]]) -> float:
        members = sorted(j for j in rows if rows[j])
        M = np.vstack([T[i], *(T[j][list(rows[j])] @ B for j in members)])
        W = np.linalg.inv(
            block_diag(Sigma[i], *(Sigma[j][np.ix_(rows[j], rows[j])] for j in members))
        )
        return float(np.trace(E @ np.linalg.inv(M.T @ W @ M) @ E.T))

    out = {}
    for ap in minimal.agents:
        i, rows = ap.id, dict(ap.rows)
        senders = [j for j in range(1, sc.system.N + 1) if adj[j - 1, i - 1]]
        while True:
            larger = [
                {**rows, j: (*rows.get(j, ()), r)}
                for j in senders
                for r in range(T[j].shape[0])
                if r not in rows.get(j, ())
            ]
            if not larger:
                break
            best = min(larger, key=lambda rs: f(i, rs))
            if not np.sqrt(f(i, best)) <= (1 - MIN_GAIN) * np.sqrt(f(i, rows)):
                break
            rows = best
        out[i] = rows
    return out


def test_the_fused_paper_plan_takes_the_rows_its_rule_chooses() -> None:
    """Agent 1 gets one float more; its noise drops by over 3x, the others' stay."""
    sc = dataclasses.replace(load_scenario(example("paper-noisy")), fuse=True)
    fused, minimal = design(sc), design(dataclasses.replace(sc, fuse=False))
    expected = _greedy_by_brute_force(sc, minimal)
    assert {a.id: a.rows for a in fused.agents} == expected
    extra = [
        sum(map(len, expected[a.id].values())) - sum(map(len, a.rows.values()))
        for a in minimal.agents
    ]
    assert extra == [1, 0, 0, 0]  # what the tolerance MIN_GAIN lets through here
    a, b = expected_noise_rms(sc, minimal), expected_noise_rms(sc, fused)
    print("\nexpected noise RMS, minimal:", a, "fused:", b)
    assert b[0] < a[0] / 3
    assert b[1:] == pytest.approx(a[1:], rel=1e-12)  # the others keep their rows


def test_weight_schedule_follows_the_rule() -> None:
    """Two measurements of a scalar, variances 1 and s(t): pieces where 5 % RMS is lost.

    For weights ``(w, 1 - w)`` the variance is ``w^2 + (1 - w)^2 s``, least at
    ``w* = s / (1 + s)`` with ``s / (1 + s)``: the expected pieces follow from that formula.
    """
    times = np.linspace(0.0, 10.0, 401)
    s = np.exp(3.0 - times)  # from 20x noisier to 20x less noisy than the first row
    Sigma = np.zeros((times.size, 2, 2))
    Sigma[:, 0, 0], Sigma[:, 1, 1] = 1.0, s
    M, E = np.ones((2, 1)), np.eye(1)
    sched = weight_schedule(M, Sigma, times, E)

    def var(w: float, k: int) -> float:
        return w * w + (1 - w) ** 2 * s[k]

    starts = [0]
    while True:  # the rule, with the scalar formula
        w = s[starts[-1]] / (1 + s[starts[-1]])
        nxt = [
            j for j in range(starts[-1] + 1, times.size) if var(w, j) > 1.05**2 * s[j] / (1 + s[j])
        ]
        if not nxt:
            break
        starts.append(nxt[0])
    assert [t for t, _ in sched] == [0.0] + [float(times[b]) for b in starts[1:]]
    assert 5 < len(sched) < 60
    for (_, W), b, e in zip(sched, starts, [*starts[1:], times.size], strict=True):
        np.testing.assert_allclose(W, np.diag([1.0, 1.0 / s[b:e].mean()]), rtol=1e-9)
    one = weight_schedule(M, np.repeat(Sigma[:1], 50, axis=0), times[:50], E)
    assert len(one) == 1 and one[0][1] == pytest.approx(np.linalg.inv(Sigma[0]))


@pytest.mark.parametrize("name", ["paper-noisy", "paper-noisy-tuned"])
def test_weights_of_the_time_keep_the_steady_gain(name: str) -> None:
    """Over 10-20 s the scheduled weights cost at most MIN_GAIN of noise RMS against the
    steady ones: at every time they are within it of the best weights of that time, which
    are at least as good as any fixed ones. From the start they are far better."""
    sc = dataclasses.replace(load_scenario(example(name)), fuse=True, duration=20.0)
    plan = design(sc)
    steady = dataclasses.replace(
        plan, agents=tuple(dataclasses.replace(a, weight_schedule=()) for a in plan.agents)
    )
    a, b = expected_noise_rms(sc, plan), expected_noise_rms(sc, steady)
    early = (sc.system.t_delta + sc.system.tau_bar, sc.system.t_delta + sc.system.tau_bar + 0.5)
    ea, eb = (
        expected_noise_rms(sc, plan, window=early),
        expected_noise_rms(sc, steady, window=early),
    )
    print(f"\n{name}: 10-20 s {a} (steady weights {b}); first 0.5 s {ea} (steady {eb})")
    for i, ap in enumerate(plan.agents):
        assert a[i] <= (1 + MIN_GAIN) * b[i]
        if ap.weight_schedule:
            assert ea[i] < eb[i]


def test_discretisation_error_follows_the_noise_std() -> None:
    """The premise of the schedule: each row's error without noise is its noise std times one
    factor (both go through Gamma(t)^-1 L): agent 2 of the tuned kernels at t_delta."""
    sc = _clean(load_scenario(example("paper-noisy-tuned")))
    sc = dataclasses.replace(sc, duration=sc.system.t_delta + 0.01, fuse=True)
    plan = design(sc)
    X = sc.plant().trajectory(sc.K)
    Y = sc.sensors().record(X)
    core = method_for(sc, plan, "kernel").core(2)
    for k in range(sc.system.k_delta + 1):
        sent = core.observe(k, Y[1][k])
    (msg,) = [m for m in sent if m.dest == 1]  # the fused plan sends agent 1 all five rows
    assert msg.rows == (0, 1, 2, 3, 4)
    err = np.abs(msg.values - plan.agent(2).T_alpha @ X[sc.system.k_delta])
    Sigma = z_cov(dataclasses.replace(sc, duration=20.0), plan)[2][sc.system.k_delta]
    ratio = err / np.sqrt(np.diag(Sigma))
    print("\nerror / noise std, rows of agent 2:", ratio)
    assert err.max() / err.min() > 100  # the rows differ by orders of magnitude ...
    assert ratio.max() / ratio.min() < 2  # ... their ratio to the noise std does not


def test_redundant_rows_are_averaged_not_dropped() -> None:
    """Agent 4's second row is twice its first: (y_1 + 2 y_2) / 5 feeds its channel."""
    plan = design(load_scenario(example("paper")))
    ch = plan.agent(4).channels[0]
    assert plan.agent(4).dropped_rows == (1,)
    assert [r for r, _ in ch.inputs] == [0, 1]
    assert [w for _, w in ch.inputs] == pytest.approx([0.2, 0.4])
    assert ch.noise_gain == pytest.approx(0.2)


def _mc_noise_rms(sc: Scenario) -> list[float]:
    """RMS over the last half of 20 s runs, pooled over SEEDS (output noise only)."""
    h = sc.K // 2
    per = []
    for s in SEEDS:
        run = run_scenario(
            dataclasses.replace(sc, system=dataclasses.replace(sc.system, seed=s)), "kernel"
        )
        per.append([np.mean((run.xhat[i, h:] - run.x[h:]) ** 2) for i in range(sc.system.N)])
    return [float(v) for v in np.sqrt(np.mean(per, axis=0))]


def test_noise_map_against_monte_carlo_and_tuning_helps() -> None:
    """Predicted noise RMS within 10 % of Monte Carlo; the tuned scenario is better in both."""
    base = load_scenario(example("paper-noisy"))
    sc = dataclasses.replace(base, duration=20.0, process_noise=ProcessNoise())
    res = tune(sc, grid=((0.25, 1.0), (0.5,), (0.25, 1.0)))
    tuned = dataclasses.replace(
        sc,
        system=dataclasses.replace(
            sc.system, omega=tuple(tuple(w) for w in res.omega), omega_bar=tuple(res.omega_bar)
        ),
    )
    lines = []
    mc = {}
    for label, s in (("shipped", sc), ("tuned", tuned)):
        pred = expected_noise_rms(s, design(s))
        mc[label] = got = _mc_noise_rms(s)
        lines.append(f"{label}: predicted {pred}, Monte Carlo {got}")
        for p, g in zip(pred, got, strict=True):
            assert abs(g / p - 1) <= 0.10, "\n".join(lines)
    print("\n" + "\n".join(lines))
    assert max(res.after) < 0.8 * max(res.before)
    assert max(mc["tuned"]) < 0.8 * max(mc["shipped"]), "\n".join(lines)


def test_plan_reports_minimal_and_fused_accuracy(tmp_path: Path) -> None:
    r = run_fdo("plan", str(example("paper-noisy")), "--json", timeout=600)
    assert r.returncode == 0, r.stderr
    acc = json.loads(r.stdout)["accuracy"]
    assert acc["window"] == [10.0, 20.0] and acc["reconstruction"] == "fresh"
    assert [a["inflow_floats"] for a in acc["minimal"]["agents"]] == [4, 1, 5, 1]
    assert [a["inflow_floats"] for a in acc["fused"]["agents"]] == [5, 1, 5, 1]
    assert acc["minimal"]["proposed_floats_per_sample"] == 11
    assert acc["fused"]["proposed_floats_per_sample"] == 12
    m = [a["noise_rms"] for a in acc["minimal"]["agents"]]
    f = [a["noise_rms"] for a in acc["fused"]["agents"]]
    assert f[0] < m[0] / 3 and f[1:] == pytest.approx(m[1:])
    # The plan file of a fused plan carries the weights and is read back unchanged.
    out = tmp_path / "plan.json"
    r = run_fdo("plan", str(example("paper-noisy")), "--fuse", "--out", str(out), timeout=600)
    assert r.returncode == 0, r.stderr
    plan, _ = read_plan(out)
    assert plan.fuse and plan.agent(1).weights is not None and plan.agent(2).weights is None
    assert plan.agent(1).M.shape == (7, 6)
    mine = design(dataclasses.replace(load_scenario(example("paper-noisy")), fuse=True)).agent(1)
    assert len(plan.agent(1).weight_schedule) == len(mine.weight_schedule) > 1
    for (t, W), (t2, W2) in zip(plan.agent(1).weight_schedule, mine.weight_schedule, strict=True):
        assert t == t2 and np.array_equal(W, W2)


def test_tune_needs_output_noise(tmp_path: Path) -> None:
    r = run_fdo("tune", str(example("paper")), "--out", str(tmp_path / "t.toml"))
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == [
        "fdo: error: noise.output: expected output noise to tune against, found none"
    ]
    assert not (tmp_path / "t.toml").exists()
