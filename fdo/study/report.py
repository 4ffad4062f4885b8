"""The comparison report: the paper's Section V figures, accuracy and bandwidth tables."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from fdo.study.compare import Variant, bandwidth, ratios
from fdo.study.figures import NO_MATPLOTLIB, _plt, available, plot_rate_tradeoff, plot_states
from fdo.study.rates import RateStudy, rate_table

HOW = {
    True: "every agent a separate process over Eclipse Zenoh",
    False: "in one process, messages through the same netem model as the swarm",
}
COLORS = {"kernel": "tab:blue", "luenberger": "tab:red", "finite-time": "tab:green"}
LABELS = {
    "kernel": "kernel (fixed-time, this paper)",
    "luenberger": "Luenberger-type (Han et al. 2019)",
    "finite-time": "finite-time (Silm et al. 2019 style)",
}
ABOUT = {
    "kernel": "each agent estimates its locally observable coordinates with a kernel-based "
    "(Volterra) observer that is exact after t_delta, receives only the missing rows from its "
    "complementary-neighbour set (relayed over several hops where needed), time-stamped, and "
    "rebuilds the state delayed by tau_bar, predicted forward with e^{A tau_bar}",
    "luenberger": "each agent runs a full-order observer with local output injection and "
    "consensus on its in-neighbours' full n-dimensional estimates, sent every sample on every "
    "edge (asymptotic convergence, no delay compensation)",
    "finite-time": "like the Luenberger-type observer but with homogeneous sign-power "
    "injections (finite-time convergence from a given initial error), full estimates on every "
    "edge",
}


def _errors(r: Any) -> np.ndarray:
    return np.asarray(np.linalg.norm(r.xhat - r.x[None], axis=-1))


def fig_agent_states(path: Path, v: Variant, agent: int = 1) -> None:
    """Paper Fig. 1: the states and one agent's estimates, kernel against Luenberger."""
    if not available():
        return
    plt = _plt(True)
    sc = v.scenario
    any_r = next(iter(v.results.values()))
    t, x = any_r.t, any_r.x
    n = x.shape[1]
    fig, axes = plt.subplots(
        (n + 1) // 2, 2, figsize=(10, 2.0 * ((n + 1) // 2)), sharex=True, squeeze=False
    )
    for j in range(n):
        ax = axes[j // 2][j % 2]
        ax.plot(t, x[:, j], color="black", lw=2, label="true")
        for name in ("kernel", "luenberger"):
            if name in v.results:
                ax.plot(
                    t,
                    v.results[name].xhat[agent - 1, :, j],
                    color=COLORS[name],
                    lw=1,
                    ls="--",
                    label=LABELS[name],
                )
        ax.axvline(sc.system.t_delta + sc.system.tau_bar, color="grey", ls=":", lw=1)
        lo, hi = float(x[:, j].min()), float(x[:, j].max())
        pad = 0.6 * max(hi - lo, 1e-3)
        ax.set_ylim(lo - pad, hi + pad)
        ax.set_ylabel(f"$x_{j + 1}$")
    for ax in axes[-1]:
        ax.set_xlabel("t (s)")
    if n % 2:
        axes[-1][-1].axis("off")
    axes[0][0].legend(fontsize=7)
    fig.suptitle(f"States and agent {agent}'s estimates, {v.title}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def fig_method_errors(path: Path, v: Variant) -> None:
    """Paper Figs. 2-3: every method's error norm (one thin line per agent), Kalman dashed."""
    if not available():
        return
    plt = _plt(True)
    sc = v.scenario
    fig, ax = plt.subplots(figsize=(10, 4.2))
    for name, r in v.results.items():
        E = _errors(r)
        for i, e in enumerate(E):
            ax.semilogy(
                r.t,
                np.maximum(e, 1e-16),
                color=COLORS.get(name),
                lw=0.8,
                alpha=0.8,
                label=LABELS.get(name, name) if i == 0 else None,
            )
    if v.kalman_xhat is not None:
        r0 = next(iter(v.results.values()))
        ek = np.linalg.norm(v.kalman_xhat - r0.x, axis=1)
        ax.semilogy(
            r0.t,
            np.maximum(ek, 1e-16),
            color="black",
            ls="--",
            lw=1,
            label="model-matched centralised Kalman (all outputs, no delay)",
        )
    ax.axvline(
        sc.system.t_delta + sc.system.tau_bar,
        color="grey",
        ls=":",
        lw=1.2,
        label=f"$t_\\delta + \\bar\\tau$ = {sc.system.t_delta + sc.system.tau_bar:g} s",
    )
    ax.set_xlabel("t (s)")
    ax.set_ylabel("$|\\hat x_i - x|$ (every agent)")
    ax.set_title(f"Estimation errors, {v.title}")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def fig_kernel_states(path: Path, v: Variant) -> None:
    """Paper Fig. 4: the kernel method's estimates under delay and noise."""
    r = v.results["kernel"]
    sc = v.scenario
    plot_states(
        path,
        r.t,
        r.x,
        r.xhat,
        sc.system.t_delta + sc.system.tau_bar,
        f"Kernel method, every agent, {v.title} ($t_\\delta + \\bar\\tau$ marked)",
    )


def _g(x: float | None, fmt: str = ".2e") -> str:
    return "-" if x is None else format(x, fmt)


def accuracy_table(v: Variant) -> list[str]:
    ft = v.scenario.system.t_delta + v.scenario.system.tau_bar
    dur = v.scenario.duration
    lines = [
        f"Steady-state RMS over the last half of the run, [{dur / 2:g}, {dur:g}] s.",
        "",
        f"| method | agent | converged at (s) | max error after {ft:g} s | steady-state RMS |",
        "|---|---|---|---|---|",
    ]
    for name, r in v.results.items():
        for a in r.metrics.agents:
            acc = a.accuracy
            lines.append(
                f"| {name} | {a.id} | {_g(acc.convergence_time, '.3f')} | "
                f"{_g(acc.max_error_after_fixed_time)} | {_g(acc.rms_steady)} |"
            )
    for k in _references(v):
        lines.append(
            f"| centralised Kalman, {k.get('model', 'white-noise model')}{_q(k)} | all outputs | "
            f"{_g(k.get('convergence_time'), '.3f')} | "
            f"{_g(k.get('max_error_after_fixed_time'))} | {_g(k.get('rms_steady'))} |"
        )
    return lines


def _references(v: Variant) -> list[dict[str, Any]]:
    """The centralised references of a variant, the model-matched filter first."""
    return ([v.kalman] if v.kalman else []) + v.references


def _q(k: dict[str, Any]) -> str:
    return f" (q = {k['q']:.2g})" if "q" in k else ""


def bandwidth_table(v: Variant, bw: dict[str, Any]) -> list[str]:
    dur = v.scenario.duration
    rat = ratios(bw)
    lines = [
        "| method | edge | floats/sample | messages/s | payload B/s | wire B/s |",
        "|---|---|---|---|---|---|",
    ]
    for name, b in bw.items():
        for e in b["edges"]:
            lines.append(
                f"| {name} | {e['src']} -> {e['dst']} | {e['floats_per_sending_sample']:.3g} | "
                f"{e['messages_per_second']:.0f} | {e['payload_bytes_per_second']:.0f} | "
                f"{_g(e['wire_bytes_per_second'], '.0f')} |"
            )
        t = b["totals"]
        wire = None if t["wire_bytes"] is None else t["wire_bytes"] / dur
        lines.append(
            f"| **{name}** | **total** | **{t['floats_per_sending_sample']:.3g}** | "
            f"**{t['messages'] / dur:.0f}** | **{t['payload_bytes'] / dur:.0f}** | "
            f"**{_g(wire, '.0f')}** |"
        )
    if rat:
        lines += [
            "",
            "| method | floats | messages | payload bytes | wire bytes |",
            "|---|---|---|---|---|",
        ]
        for name, r in rat.items():
            lines.append(
                f"| {name} / luenberger | {_g(r['floats_per_sending_sample'], '.3f')} | "
                f"{_g(r['messages'], '.3f')} | {_g(r['payload_bytes'], '.3f')} | "
                f"{_g(r['wire_bytes'], '.3f')} |"
            )
    return lines


def findings(variants: list[Variant]) -> list[str]:
    """Plain statements with the measured numbers (no claim without a number)."""
    out = []
    for v in variants:
        ft = v.scenario.system.t_delta + v.scenario.system.tau_bar
        for name, r in v.results.items():
            accs = [a.accuracy for a in r.metrics.agents]
            worst = max((a.max_error_after_fixed_time or np.inf) for a in accs)
            rms = [a.rms_steady for a in accs]
            out.append(
                f"- {v.title}: **{name}**: largest error after {ft:g} s over all agents "
                f"{worst:.2e}; steady-state RMS per agent " + ", ".join(_g(x) for x in rms) + "."
            )
        refs = _references(v)
        if refs:
            out.append(
                f"- {v.title}: centralised Kalman references' steady-state RMS (all outputs, "
                "no delay): "
                + ", ".join(
                    f"{k.get('model', 'white-noise model')}{_q(k)} {_g(k.get('rms_steady'))}"
                    for k in refs
                )
                + "."
            )
        out += _advantage(v)
    return out


def _advantage(v: Variant) -> list[str]:
    """The kernel method's worst steady-state RMS against each other method's, as measured."""
    worst = {
        name: max((a.accuracy.rms_steady or np.inf) for a in r.metrics.agents)
        for name, r in v.results.items()
    }
    if "kernel" not in worst or len(worst) < 2 or not v.scenario.noisy:
        return []
    dur = v.scenario.duration
    parts = [
        f"{name} {w:.2e} ({w / worst['kernel']:.1f}x)"
        for name, w in worst.items()
        if name != "kernel"
    ]
    return [
        f"- {v.title}: worst agent's steady-state RMS over [{dur / 2:g}, {dur:g}] s: kernel "
        f"{worst['kernel']:.2e}; " + ", ".join(parts) + " with the scenario's baseline settings "
        "(their tuning sweep: docs/baselines.md)."
    ]


def rate_section(out: Path, study: RateStudy) -> list[str]:
    """report.md's rate study: the figure ``fig_rates.png``, the table and the verdict on the
    target (10x fewer payload bytes than m = 1 at no more than 1.5x its steady-state RMS)."""
    b = study.base
    plot_rate_tradeoff(
        out / "fig_rates.png",
        [
            (
                r.short,
                r.payload_bytes,
                r.rms_worst,
                r.event,
            )
            for r in study.rows
        ],
        (b.payload_bytes, b.rms_worst),
        f"kernel method, {study.title}, RMS over [{study.window[0]:g}, {study.window[1]:g}] s",
    )
    best = study.best()
    if best is None:
        verdict = (
            "No setting reaches the target (10x fewer payload bytes than m = 1 at no more "
            "than 1.5x its steady-state RMS) on this case."
        )
    else:
        verdict = (
            f"Target (10x fewer payload bytes than m = 1 at no more than 1.5x its RMS): met; "
            f"the fewest bytes within 1.5x is **{best.label}**: "
            f"{b.payload_bytes / best.payload_bytes:.1f}x fewer bytes at "
            f"{best.rms_worst / b.rms_worst:.2f}x the RMS."
        )
    return [
        "## Bandwidth against accuracy (reduced-rate and event-triggered sending)",
        "",
        f"The kernel method on the {study.title} case, {study.duration:g} s, steady-state RMS "
        f"of the worst agent over [{study.window[0]:g}, {study.window[1]:g}] s; receivers "
        "predict the newest rows forward with e^{A (t - s)} (docs/scenario.md, `[rate]`). "
        "Payload bytes are every edge's bundles over the whole run, markers included.",
        "",
        "![payload bytes against steady-state RMS](fig_rates.png)"
        if available()
        else f"Figure {NO_MATPLOTLIB}.",
        "",
        *rate_table(study),
        "",
        verdict,
        "",
    ]


def write_report(
    out: Path, variants: list[Variant], swarm: bool, rates: RateStudy | None = None
) -> dict[str, Any]:
    """report.md, the figures and bandwidth.json; returns bandwidth.json's content.

    With ``rates`` (``fdo compare --rates``) the report gains the rate study's section.
    """
    out.mkdir(parents=True, exist_ok=True)
    by = {v.key: v for v in variants}
    figs: list[tuple[str, str]] = []
    if "delay-free" in by and "luenberger" in by["delay-free"].results:
        fig_agent_states(out / "fig1_states_delay_free.png", by["delay-free"])
        figs.append(
            (
                "fig1_states_delay_free.png",
                "Fig. 1: states and agent 1's estimates, delay-free and noise-free",
            )
        )
    for key, label, name in (
        ("delayed", "Fig. 2", "fig2_errors_delayed.png"),
        ("noisy", "Fig. 3", "fig3_errors_delayed_noisy.png"),
    ):
        if key in by:
            fig_method_errors(out / name, by[key])
            figs.append((name, f"{label}: estimation errors of every method, {by[key].title}"))
    if "noisy" in by and "kernel" in by["noisy"].results:
        fig_kernel_states(out / "fig4_kernel_states_noisy.png", by["noisy"])
        figs.append(
            (
                "fig4_kernel_states_noisy.png",
                f"Fig. 4: the kernel method's estimates, {by['noisy'].title}",
            )
        )
    if not figs:  # a single scenario without variants
        v = variants[0]
        if "luenberger" in v.results:
            fig_agent_states(out / "fig_states.png", v)
            figs.append(("fig_states.png", f"states and agent 1's estimates, {v.title}"))
        fig_method_errors(out / "fig_errors.png", v)
        figs.append(("fig_errors.png", f"estimation errors of every method, {v.title}"))
    bw_variant = by.get("delayed", variants[0])
    bw = bandwidth(bw_variant)
    sc = variants[0].scenario
    lines = [
        f"# fdo comparison: {sc.name.rsplit('-', 1)[0] if len(variants) > 1 else sc.name}",
        "",
        "## What was run",
        "",
        f"A linear plant x' = Ax with n = {sc.system.n} states is sensed by N = {sc.system.N} "
        "agents; agent i "
        "sees only y_i = C_i x and talks to its neighbours in a directed graph. Each method "
        "below ran on the same plant trajectory, the same output noise and the same network "
        f"delays ({HOW[swarm]}), "
        f"sampled every {sc.system.dt:g} s for {sc.duration:g} s.",
        "",
    ]
    for name in variants[0].results:
        lines.append(f"- **{LABELS.get(name, name)}**: {ABOUT.get(name, '')}.")
    om = sorted(
        {(tuple(w), wb) for w, wb in zip(sc.system.omega, sc.system.omega_bar, strict=True)}
    )
    params = "; ".join(f"omega = {list(w)}, omega_bar = {wb:g}" for w, wb in om)
    lines += [
        "",
        f"Cases (kernel parameters from the scenario: {params}; `fdo tune` chooses them for "
        "noise, docs/accuracy.md):",
        "",
    ]
    for v in variants:
        lines.append(
            f"- **{v.title}** (`{v.scenario.path}`, {v.scenario.duration:g} s, "
            f"{v.scenario.system.reconstruction} reconstruction)"
        )
    lines += ["", "## Figures", ""]
    if not available():  # the slim install: the tables without the PNGs, said so
        figs = []
        lines += [f"Figures {NO_MATPLOTLIB}.", ""]
    for f, cap in figs:
        lines += [f"![{cap}]({f})", "", f"*{cap}.*", ""]
    lines += ["## Accuracy", ""]
    for v in variants:
        lines += [f"### {v.title}", "", *accuracy_table(v), ""]
    lines += [
        "## Bandwidth",
        "",
        f"On the {bw_variant.title} case. Floats per sample count the "
        "samples an edge is in use (the kernel method sends from t_delta on). Wire bytes are "
        + (
            "measured below Zenoh from the TCP sockets of each link (see docs/network.md)."
            if swarm
            else "not measured in process: run `fdo compare --swarm`."
        ),
        "",
        *bandwidth_table(bw_variant, bw),
        "",
        "## Findings",
        "",
        *findings(variants),
        "",
    ]
    if rates is not None:
        lines += rate_section(out, rates)
    design = [(n, r.design) for n, r in variants[0].results.items() if r.design]
    if design:
        lines += ["## Baseline designs", ""]
        for n, d in design:
            lines.append(f"- {n}: " + ", ".join(f"{k} = {v}" for k, v in d.items()))
        lines.append("")
    (out / "report.md").write_text("\n".join(lines))
    doc = {"methods": bw, "case": bw_variant.key, "duration": sc.duration, "swarm": swarm}
    if rates is not None:
        doc["rates"] = rates.to_dict()
    return doc
