"""Accuracy of the kernel observer against discretisation and kernel parameters.

``python -m benchmarks.bench_accuracy`` prints markdown tables (docs/accuracy.md quotes them):

A. the noise-free error floor, ``max_i max_{t >= t_delta + tau_bar} |x_hat_i - x|``, on
   ``examples/paper.toml`` against ``dt`` and the interpolation between samples;
B. against the kernel parameters (the same ``omega_h``, ``omega_bar`` for every agent): the
   noise-free floor, ``cond Gamma(t_delta)`` of the order-5 channel, the steady-state RMS of
   every agent on ``examples/paper-noisy.toml`` (its one noise realisation) beside the
   model-matched centralised Kalman reference of ``fdo.study.metrics.evaluate``, and the
   *expected* RMS of the worst agent (below);
C. the parameters shipped in ``examples/paper-noisy.toml`` on the scenario's noise and on
   other noise seeds, and the same parameters noise-free on ``examples/paper.toml``;
D. old against shipped parameters: the expected RMS split into its deterministic part (the
   process disturbance) and its noise part, the noise part's lower bound, and the noise
   standard deviation over time after the fixed time.

Expected RMS. The kernel estimate is linear in the samples, so its error is a deterministic
part (the disturbance ``0.1 sin 50 t``, computed by a run with output noise off) plus a noise
part whose covariance is exact: each channel's basis integrals ``I`` follow
``I_m = decay o I_{m-1} + (W o e(t_{m-1})) [n_{m-3} .. n_m]``, so the covariance of
``[I; n_{m-2}; n_{m-1}; n_m]`` is propagated step by step, mapped through ``Gamma^{-1} L``
to ``z_hat``, and through ``e^{A tau_bar} M_i^{-1}`` (own and received rows are independent,
every agent's sensor noise being its own) to ``x_hat_i``. The last half's mean squared error
is the mean of the two, so the expected RMS needs no noise seed; it agrees with Monte Carlo
over seeds to within the latter's spread.

Lower bound. Whatever the kernels, ``z_hat`` of a channel is a linear function of that
channel's samples, exact for every noise-free model trajectory: an unbiased linear estimate.
Its covariance is at least that of the least-squares (Gauss-Markov) estimate from the same
samples, ``(sum_k psi_k psi_k^T / sigma^2)^{-1}`` with ``y_k = psi_k^T z(t_m) + n_k``, and so is
the agent's, through the same fixed ``e^{A tau_bar} M_i^{-1}``. That bounds the noise part
for any ``omega_h``, ``omega_bar``.

``--quick`` skips ``dt = 1e-4`` and the expected-RMS columns and uses fewer seeds.

``--references [--seeds N]`` prints only table R instead: every agent's RMS over the
centralised references' (fdo.study.reference: model-matched, random-walk with ``q`` tuned on
the window over all seeds, white-noise model), as a mean per-seed ratio with its 95 %
confidence interval (Student's t over ``N`` seeds, default 32), on the transient window
``[t_delta + tau_bar, 10]`` s and the steady window ``[10, 20]`` s of 20 s runs of
``examples/paper-noisy.toml`` and ``examples/paper-noisy-tuned.toml`` as shipped (fresh
reconstruction, minimal plan). RMS is the metrics' ``rms_steady``, per component:
``sqrt(mean_{k, j} e_kj^2)`` (the error norm's RMS is ``sqrt(n)`` times it). The seeds run
one after another in this process; the references take the seeds four at a time.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from collections.abc import Sequence
from typing import Any

import numpy as np
from scipy.linalg import expm
from scipy.stats import t as student

from fdo.agent.kernel import KernelChannel
from fdo.agent.noise_map import block_diag_series, channel_cov
from fdo.config.design import design, method_for
from fdo.config.scenario import OutputNoise, Scenario
from fdo.config.scenario import load_scenario as _load
from fdo.engine.inprocess import run_method, run_scenario
from fdo.study import reference as kref
from fdo.study.metrics import evaluate, kalman_reference
from fdo.types import Array

CLEAN = "examples/paper.toml"
NOISY = "examples/paper-noisy.toml"
OMEGA_SETS = {
    "1..5": [1.0, 2.0, 3.0, 4.0, 5.0],
    "0.5..2.5": [0.5, 1.0, 1.5, 2.0, 2.5],
    "2..10": [2.0, 4.0, 6.0, 8.0, 10.0],
}
OMEGA_BARS = [1.0, 1.5, 2.0, 3.0, 5.0]
#: The parameters the examples had before the noise study (still those of paper.toml).
OLD = ([1.0, 2.0, 3.0, 4.0, 5.0], 2.0)


def load_scenario(path: str) -> Scenario:
    """The scenario in the paper's fixed-lag form (bench_beyond compares it with the fresh one)."""
    return dataclasses.replace(
        (sc_ := _load(path)), system=dataclasses.replace(sc_.system, reconstruction="fixed-lag")
    )


def with_params(
    sc: Scenario, omega: Sequence[Sequence[float]], omega_bar: Sequence[float]
) -> Scenario:
    return dataclasses.replace(
        sc,
        system=dataclasses.replace(
            sc.system, omega=tuple(tuple(w) for w in omega), omega_bar=tuple(omega_bar)
        ),
    )


def common(sc: Scenario, omega: list[float], omega_bar: float) -> Scenario:
    return with_params(sc, [omega] * sc.system.N, [omega_bar] * sc.system.N)


def kernel_metrics(sc: Scenario, kalman: bool = False) -> dict[str, Any]:
    """``fdo.study.metrics.evaluate`` of an in-process kernel run, as metrics.json holds it."""
    return evaluate(sc, run_scenario(sc, "kernel"), kalman=kalman).to_dict()


def floor(m: dict[str, Any]) -> float:
    """The largest error of any agent after ``t_delta + tau_bar``."""
    return max(float(a["max_error_after_fixed_time"]) for a in m["agents"])


def rms(m: dict[str, Any]) -> list[float]:
    return [float(a["rms_steady"]) for a in m["agents"]]


def kalman_rms(sc: Scenario) -> float:
    """Steady-state RMS of the model-matched Kalman reference (the metric's last half)."""
    X = sc.plant().trajectory(sc.K)
    Y = sc.sensors().record(X)
    xk, _ = kalman_reference(sc, X, Y)
    h = sc.K // 2
    return float(np.sqrt(np.mean((xk[h:] - X[h:]) ** 2)))


def cond_gamma(omega: list[float], omega_bar: float, t: float, dt: float, r: int = 5) -> float:
    """``cond(Gamma(t))`` of an order-``r`` channel (it depends on omega, omega_bar, t only)."""
    ch = KernelChannel(np.zeros(r), omega, omega_bar, dt)
    for _ in range(round(t / dt) + 1):
        ch.update(0.0)
    return float(np.linalg.cond(ch.gamma()))


# --- expected RMS -------------------------------------------------------------------------


def channel_noise_cov(ch: KernelChannel, K: int, var: float, first: int) -> Array:
    """Covariance of ``z_hat(t_m)`` (K, r, r): :func:`fdo.agent.noise_map.channel_cov`."""
    return channel_cov(ch, K, first, var)


def unbiased_bound_cov(a: Array, K: int, var: float, dt: float, first: int) -> Array:
    """Covariance of the least-squares ``z(t_m)`` from ``y_0 .. y_m`` (K, r, r): the bound.

    In canonical coordinates ``z' = A_z z`` (first column ``a_{r-1} .. a_0``, ones above the
    diagonal) and ``y = z_0``. It is computed as a Kalman filter without process noise from a
    diffuse prior (1e10, the limit is reached from 1e8 on), in Joseph form: the information
    form would need the inverse of a matrix whose condition grows like ``e^{8 t}`` here.
    """
    r = a.size
    Az = np.zeros((r, r))
    Az[:, 0] = a[::-1]
    Az[:-1, 1:] = np.eye(r - 1)
    Phi = expm(Az * dt)
    e0 = np.zeros(r)
    e0[0] = 1.0
    P = 1e10 * np.eye(r)
    out = np.full((K, r, r), np.nan)
    for m in range(K):
        if m:
            P = Phi @ P @ Phi.T
        gain = P @ e0 / (e0 @ P @ e0 + var)
        IKH = np.eye(r) - np.outer(gain, e0)
        P = IKH @ P @ IKH.T + var * np.outer(gain, gain)
        if m >= first:
            out[m] = P
    return out


def noise_var_x(sc: Scenario, bound: bool = False) -> list[Array]:
    """Per agent, ``tr Cov(x_hat_i(t_k)) / n`` for every sample (NaN where undefined)."""
    plan = design(sc)
    var = sc.output_noise.bound**2 / 3.0
    K, D, n = sc.K, sc.system.D, sc.system.n
    first = sc.system.k_delta
    zc: dict[int, Array] = {}
    for ap in plan.agents:
        blocks = []
        for chp in ap.channels:
            if bound:
                blocks.append(
                    unbiased_bound_cov(chp.a, K, var * chp.noise_gain, sc.system.dt, first)
                )
            else:
                om, wb = list(sc.system.omega[ap.id - 1]), sc.system.omega_bar[ap.id - 1]
                ch = KernelChannel(chp.a, om, wb, sc.system.dt, sc.system.interpolation)
                blocks.append(channel_noise_cov(ch, K, var * chp.noise_gain, first))
        zc[ap.id] = block_diag_series(blocks)
    out = []
    for ap in plan.agents:
        Rm = expm(sc.system.A * (D * sc.system.dt)) @ np.linalg.inv(ap.M)
        parts = [zc[ap.id][:, list(ap.own_rows)][:, :, list(ap.own_rows)]]
        parts += [zc[j][:, list(ap.rows[j])][:, :, list(ap.rows[j])] for j in ap.cn]
        B = block_diag_series(parts)  # Cov of [z_i(own); z*_j ...] at each sample
        v = np.full(K, np.nan)
        v[D:] = np.einsum("ij,kjl,il->k", Rm, B[: K - D], Rm) / n
        out.append(v)
    return out


def expected_rms(sc: Scenario) -> list[tuple[float, float, float]]:
    """Per agent: expected RMS over the last half, and its deterministic and noise parts."""
    det = run_scenario(dataclasses.replace(sc, output_noise=OutputNoise()), "kernel")
    h = sc.K // 2
    out = []
    for i, v in enumerate(noise_var_x(sc)):
        d2 = float(np.mean((det.xhat[i, h:] - det.x[h:]) ** 2))
        n2 = float(np.mean(v[h:]))
        out.append((float(np.sqrt(d2 + n2)), float(np.sqrt(d2)), float(np.sqrt(n2))))
    return out


# --- tables -------------------------------------------------------------------------------


def table_dt(quick: bool) -> None:
    print("\n### A. Noise-free error floor against dt and interpolation (examples/paper.toml)\n")
    print("| dt | samples | linear | cubic |")
    print("|---|---|---|---|")
    base = load_scenario(CLEAN)
    for dt in [1e-2, 1e-3] + ([] if quick else [1e-4]):
        row = []
        for interp in ("linear", "cubic"):
            sc = dataclasses.replace(
                base, system=dataclasses.replace(base.system, dt=dt, interpolation=interp)
            )
            row.append(floor(kernel_metrics(sc)))
        print(f"| {dt:g} | {sc.K} | {row[0]:.1e} | {row[1]:.1e} |", flush=True)


def table_params(quick: bool, ref: float) -> None:
    clean, noisy = load_scenario(CLEAN), load_scenario(NOISY)
    print(
        "\n### B. Against the kernel parameters (every agent the same; model-matched Kalman RMS "
        f"{ref:.2e} on this noise, 3x = {3 * ref:.2e})\n"
    )
    print(
        "| omega_h | omega_bar | noise-free floor | cond Gamma(t_delta) | "
        "RMS agent 1 | 2 | 3 | 4 | worst / model-matched | expected RMS, worst agent |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for name, om in OMEGA_SETS.items():
        for wb in OMEGA_BARS:
            fl = floor(kernel_metrics(common(clean, om, wb)))
            r = rms(kernel_metrics(common(noisy, om, wb)))
            cg = cond_gamma(om, wb, clean.system.t_delta, clean.system.dt)
            ex = "-" if quick else f"{max(t[0] for t in expected_rms(common(noisy, om, wb))):.2e}"
            cells = " | ".join(f"{x:.2e}" for x in r)
            print(
                f"| {name} | {wb:g} | {fl:.1e} | {cg:.1e} | {cells} | {max(r) / ref:.2f} | {ex} |",
                flush=True,
            )


def table_shipped(quick: bool) -> list[float]:
    clean, noisy = load_scenario(CLEAN), load_scenario(NOISY)
    print(f"\n### C. The parameters shipped in {NOISY}\n")
    for i in range(noisy.system.N):
        print(
            f"- agent {i + 1}: omega = {noisy.system.omega[i]}, omega_bar = "
            f"{noisy.system.omega_bar[i]:g}"
        )
    same = with_params(clean, noisy.system.omega, noisy.system.omega_bar)
    fl = floor(kernel_metrics(same))
    print(f"\nnoise-free floor with these parameters on {CLEAN}: {fl:.1e}")
    print("\n| noise seed | model-matched RMS | RMS agent 1 | 2 | 3 | 4 | worst / model-matched |")
    print("|---|---|---|---|---|---|---|")
    refs, runs = [], []
    for seed in range(4 if quick else 8):
        sc = dataclasses.replace(noisy, system=dataclasses.replace(noisy.system, seed=seed))
        refs.append(kalman_rms(sc))
        runs.append(rms(kernel_metrics(sc)))
        mark = " (the scenario's)" if seed == noisy.system.seed else ""
        cells = " | ".join(f"{x:.2e}" for x in runs[-1])
        print(f"| {seed}{mark} | {refs[-1]:.2e} | {cells} | {max(runs[-1]) / refs[-1]:.2f} |")
    k = float(np.sqrt(np.mean(np.square(refs))))
    pooled = np.sqrt(np.mean(np.square(runs), axis=0))
    cells = " | ".join(f"{x:.2e}" for x in pooled)
    print(f"| pooled (RMS over seeds) | {k:.2e} | {cells} | {max(pooled) / k:.2f} |")
    return refs


def table_analysis(refs: list[float]) -> None:
    noisy = load_scenario(NOISY)
    k = float(np.sqrt(np.mean(np.square(refs))))
    print(
        "\n### D. Expected RMS (no seed), its parts, and the bound for unbiased estimates "
        f"(model-matched Kalman, pooled over {len(refs)} seeds: {k:.2e})\n"
    )
    print("| parameters | agent | expected RMS | disturbance part | noise part | / model-matched |")
    print("|---|---|---|---|---|---|")
    shipped = (noisy.system.omega, noisy.system.omega_bar)
    for label, (om, wb) in (
        ("old: 1..5, 2", ([OLD[0]] * noisy.system.N, [OLD[1]] * noisy.system.N)),
        ("shipped", shipped),
    ):
        for i, (tot, d, nz) in enumerate(expected_rms(with_params(noisy, om, wb)), 1):
            print(f"| {label} | {i} | {tot:.2e} | {d:.2e} | {nz:.2e} | {tot / k:.2f} |")
    bound = noise_var_x(noisy, bound=True)
    h = noisy.K // 2
    cells = ", ".join(
        f"agent {i}: {np.sqrt(np.mean(v[h:])):.2e} ({np.sqrt(np.mean(v[h:])) / k:.2f}x)"
        for i, v in enumerate(bound, 1)
    )
    print(f"\nlower bound on the noise part alone (any kernel parameters): {cells}")
    times = [1.27, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0]
    print("\nNoise standard deviation per state of agent 1 over time:\n")
    print("| t (s) | " + " | ".join(f"{t:g}" for t in times) + " |")
    print("|---" * (len(times) + 1) + "|")
    for label, (om, wb) in (
        ("old: 1..5, 2", ([OLD[0]] * noisy.system.N, [OLD[1]] * noisy.system.N)),
        ("shipped", shipped),
    ):
        v = noise_var_x(with_params(noisy, om, wb))[0]
        cells = " | ".join(f"{np.sqrt(v[round(t / noisy.system.dt)]):.1e}" for t in times)
        print(f"| {label} | {cells} |")
    cells = " | ".join(f"{np.sqrt(bound[0][round(t / noisy.system.dt)]):.1e}" for t in times)
    print(f"| bound | {cells} |")


# --- R: against the centralised references -----------------------------------------------

TUNED = "examples/paper-noisy-tuned.toml"
#: Seeds whose references are filtered in one pass (memory: 14 filters x 4 x 20001 x 6).
CHUNK = 4


def _ci(r: Array) -> str:
    """``mean [lo, hi]`` of per-seed ratios: Student's t 95 % interval of the mean."""
    m = float(np.mean(r))
    h = float(student.ppf(0.975, r.size - 1) * np.std(r, ddof=1) / np.sqrt(r.size))
    return f"{m:.2f} [{m - h:.2f}, {m + h:.2f}]"


def table_references(seeds: list[int]) -> None:
    """Table R (module docstring)."""
    scs = {
        "paper-noisy": _load(NOISY).with_duration(20.0),
        "paper-noisy-tuned": _load(TUNED).with_duration(20.0),
    }
    base = scs["paper-noisy"]
    dt, K = base.system.dt, base.K
    k0 = round((base.system.t_delta + base.system.tau_bar) / dt)
    wins = {
        f"[{k0 * dt:g}, 10]": slice(k0, round(10.0 / dt)),
        "[10, 20]": slice(round(10.0 / dt), K),
    }
    plans = {name: design(sc) for name, sc in scs.items()}
    C = np.vstack(base.system.C)
    G = kref.Q_GRID.size
    agent_ms = {name: np.zeros((len(seeds), sc.system.N, len(wins))) for name, sc in scs.items()}
    ref_ms = {r: np.zeros((len(seeds), len(wins))) for r in (kref.MODEL_MATCHED, kref.WHITE_NOISE)}
    grid_ms = np.zeros((G, len(seeds), len(wins)))
    t0 = time.perf_counter()

    def ms(xh: Array, x: Array, w: slice) -> Array:
        return np.asarray(np.mean((xh[..., w, :] - x[..., w, :]) ** 2, axis=(-1, -2)))

    for c in range(0, len(seeds), CHUNK):
        part = seeds[c : c + CHUNK]
        Xs, Ys = [], []
        for j, s in enumerate(part, start=c):
            sc_s = dataclasses.replace(base, system=dataclasses.replace(base.system, seed=s))
            X = sc_s.plant().trajectory(K)
            Y = sc_s.sensors().record(X)
            Xs.append(X)
            Ys.append(np.hstack(Y))
            for name, sc in scs.items():
                sc_k = dataclasses.replace(sc, system=dataclasses.replace(sc.system, seed=s))
                m = method_for(sc_k, plans[name], "kernel")
                run = run_method(m, X, Y, sc_k.netem, dt, sc_k.system.adjacency)
                for i in range(sc.system.N):
                    agent_ms[name][j, i] = [ms(run.xhat[i], X, w) for w in wins.values()]
            print(f"seed {s}: agents done ({time.perf_counter() - t0:.0f} s)", file=sys.stderr)
        Xa, Ya = np.array(Xs), np.array(Ys)
        pn = base.process_noise
        x_mm, _, x_wn, p_wn, x_g = kref.reference_estimates(
            base.system.A, C, dt, pn, base.output_noise.bound, Ya
        )
        sl = slice(c, c + len(part))
        for wi, w in enumerate(wins.values()):
            ref_ms[kref.MODEL_MATCHED][sl, wi] = ms(x_mm, Xa, w)
            ref_ms[kref.WHITE_NOISE][sl, wi] = ms(x_wn, Xa, w)
            grid_ms[:, sl, wi] = ms(x_g, Xa[None], w)
        print(f"seeds {part}: references done ({time.perf_counter() - t0:.0f} s)", file=sys.stderr)
    best = np.argmin(grid_ms.mean(axis=1), axis=0)  # per window, pooled over the seeds
    rw = np.stack([grid_ms[best[wi], :, wi] for wi in range(len(wins))], axis=1)
    refs_all = {**ref_ms, kref.RANDOM_WALK: rw}
    print(
        f"\n### R. Against the centralised references ({len(seeds)} seeds "
        f"{seeds[0]}..{seeds[-1]}, 20 s runs, dt = {dt:g} s)\n"
    )
    print("| reference | window | RMS, mean over seeds | q |")
    print("|---|---|---|---|")
    for label, v in refs_all.items():
        for wi, wname in enumerate(wins):
            q = (
                f"{kref.Q_GRID[best[wi]]:.0e} (grid 0, 1e-14 .. 1e-4)"
                if label == kref.RANDOM_WALK
                else (f"{p_wn['q']:.1e}" if label == kref.WHITE_NOISE else "-")
            )
            print(f"| {label} | {wname} | {np.mean(np.sqrt(v[:, wi])):.3e} | {q} |")
    print(
        "\nEach cell: mean over seeds of agent RMS / reference RMS (same seed), "
        "[95 % confidence interval].\n"
    )
    print(
        "| scenario | window | agent | agent RMS | / model-matched | / random-walk, q tuned "
        "| / white-noise model |"
    )
    print("|---|---|---|---|---|---|---|")
    for name, a in agent_ms.items():
        for wi, wname in enumerate(wins):
            for i in range(a.shape[1]):
                ra = np.sqrt(a[:, i, wi])
                cells = " | ".join(
                    _ci(ra / np.sqrt(refs_all[r][:, wi]))
                    for r in (kref.MODEL_MATCHED, kref.RANDOM_WALK, kref.WHITE_NOISE)
                )
                print(f"| {name} | {wname} | {i + 1} | {np.mean(ra):.3e} | {cells} |")
    print(f"\n({time.perf_counter() - t0:.0f} s)")


def main() -> None:
    if "--references" in sys.argv[1:]:
        n = int(sys.argv[sys.argv.index("--seeds") + 1]) if "--seeds" in sys.argv else 32
        table_references(list(range(n)))
        return
    quick = "--quick" in sys.argv[1:]
    t0 = time.perf_counter()
    table_dt(quick)
    ref = kalman_rms(load_scenario(NOISY))
    table_params(quick, ref)
    refs = table_shipped(quick)
    if not quick:
        table_analysis(refs)
    print(f"\n({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
