"""PNG figures of a run: states against estimates, and error norms on a log axis."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from fdo.types import Array

#: Why a run directory has no figures when matplotlib is absent (the container image).
NO_MATPLOTLIB = "skipped: matplotlib is not installed (pip install 'fdo[figures]')"
#: Why a figure asked for by a caller (``Run.plot_errors()``) cannot be drawn.
NO_FIGURE = "drawing a figure needs matplotlib, which is not installed (pip install 'fdo[figures]')"
#: Points drawn per curve at most: the figures are 1100 pixels wide, so more points only
#: cost drawing time (a 32-agent run draws 500 curves of 3000 samples).
MAX_POINTS = 1000


def _stride(K: int) -> int:
    return max(1, -(-K // MAX_POINTS))


def _peaks(t: Array, e: Array) -> tuple[Array, Array]:
    """``e`` thinned to at most :data:`MAX_POINTS` by the largest value of each run of
    samples (NaN where a whole run is NaN): on a log axis of errors the peaks are what shows."""
    s = _stride(t.size)
    if s == 1:
        return t, e
    starts = np.arange(0, t.size, s)
    return t[starts], np.fmax.reduceat(e, starts)


def available() -> bool:
    """Whether figures can be drawn: matplotlib is the optional extra ``fdo[figures]``."""
    import importlib.util

    return importlib.util.find_spec("matplotlib") is not None


def _plt(headless: bool) -> Any:
    if not available():
        # A figure handed to the caller cannot be skipped: say what to install, in one line.
        raise ModuleNotFoundError(NO_FIGURE, name="matplotlib")
    import matplotlib

    if headless:  # writing files: no display needed; a notebook keeps its own backend
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _done(fig: Any, plt: Any, path: Path | None, tight: bool = True) -> Any:
    """Save and close the figure when writing a file; else hand it to the caller."""
    if tight:
        fig.tight_layout()
    if path is None:
        return fig
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return None


#: Legend entries that fit in a corner of the first panel; more go below the panels.
PANEL_LEGEND = 9


def plot_states(
    path: Path | None,
    t: Array,
    x: Array,
    xhat: Array,
    fixed_time: float,
    title: str,
    agents: list[int] | None = None,
) -> Any:
    """One panel per state: the true state and each agent's estimate.

    The estimates of one panel are one collection of dashed lines (one artist instead of one
    per agent: drawing and layout cost per artist, and a 32-agent run has 500 curves), in the
    colours of the property cycle, so the legend names them as before. The margins are fixed
    in inches (the text is known), where a tight layout would measure every tick label.
    Writes ``path`` (PNG); with ``path=None`` returns the matplotlib Figure instead.
    """
    if path is not None and not available():
        return None  # a run directory without matplotlib: no PNG (the caller says so)
    plt = _plt(path is not None)
    from matplotlib.collections import LineCollection
    from matplotlib.lines import Line2D
    from matplotlib.ticker import NullLocator

    n = x.shape[1]
    cols = 2 if n > 1 else 1
    rows = (n + cols - 1) // cols
    show = agents if agents is not None else list(range(1, xhat.shape[0] + 1))
    below = len(show) + 1 > PANEL_LEGEND  # the legend goes under the panels
    legend_h = 0.2 * -(-(len(show) + 1) // 8) + 0.2 if below else 0.0  # inches
    height = 2.2 * rows + legend_h
    # One time span for all, not a shared axis: shared axes share one tick locator too.
    fig, axes = plt.subplots(rows, cols, figsize=(10, height), squeeze=False)
    fig.subplots_adjust(
        left=0.9 / 10,
        right=1 - 0.2 / 10,
        bottom=(0.5 + legend_h) / height,
        top=1 - 0.5 / height,
        wspace=0.3,
        hspace=0.25,
    )
    s = _stride(t.size)  # a panel is about 450 pixels wide
    ts = t[::s]
    cycle = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    colours = [cycle[q % len(cycle)] for q in range(len(show))]
    for j in range(n):
        ax = axes[j // cols][j % cols]
        ax.plot(ts, x[::s, j], color="black", lw=2.0, label="true")
        lines = [np.column_stack((ts, xhat[i - 1, ::s, j])) for i in show]
        ax.add_collection(LineCollection(lines, colors=colours, linewidths=1.0, linestyles="--"))
        ax.axvline(fixed_time, color="grey", ls=":", lw=1)
        ax.set_ylabel(f"$x_{{{j + 1}}}$")
        lo, hi = np.nanmin(x[:, j]), np.nanmax(x[:, j])
        pad = 0.5 * max(hi - lo, 1e-3)
        ax.set_ylim(lo - pad, hi + pad)
        if t.size > 1:
            ax.set_xlim(t[0], t[-1])
    for j in range(n):
        ax = axes[j // cols][j % cols]
        if j + cols < n:  # the panel below shares this time axis and shows it
            # No ticks at all: matplotlib makes each tick's lines and text at draw time (a
            # third of a 16-panel figure's 1.1 s), and these were never labelled anyway.
            ax.xaxis.set_major_locator(NullLocator())
        else:  # the lowest panel of its column (above an empty slot too)
            ax.set_xlabel("t (s)")
    for j in range(n, rows * cols):
        axes[j // cols][j % cols].axis("off")
    handles = [Line2D([], [], color="black", lw=2.0)] + [
        Line2D([], [], color=c, lw=1.0, ls="--") for c in colours
    ]
    labels = ["true"] + [f"agent {i}" for i in show]
    if below:
        fig.legend(handles, labels, loc="lower center", ncol=8, fontsize=7, frameon=False)
    else:  # "best" avoids the true curve, which the estimates follow
        axes[0][0].legend(handles, labels, fontsize=7, ncol=2)
    fig.suptitle(title, y=1 - 0.1 / height)  # in the fixed top margin, however tall
    return _done(fig, plt, path, tight=False)


def plot_errors(
    path: Path | None,
    t: Array,
    curves: dict[str, Array],
    fixed_time: float,
    title: str,
    faults: list[tuple[float, str]] | None = None,
) -> Any:
    """Error norms (one curve per label) on a log axis, with ``t_delta + tau_bar`` marked.

    ``faults``: ``(time, label)`` of each scheduled fault, marked by a red line.
    Writes ``path`` (PNG); with ``path=None`` returns the matplotlib Figure instead.
    """
    if path is not None and not available():
        return None  # a run directory without matplotlib: no PNG (the caller says so)
    plt = _plt(path is not None)
    fig, ax = plt.subplots(figsize=(10, 4))
    fig.subplots_adjust(left=0.9 / 10, right=1 - 0.2 / 10, bottom=0.55 / 4, top=1 - 0.4 / 4)
    for label, e in curves.items():
        ax.semilogy(*_peaks(t, np.maximum(e, 1e-16)), lw=1.0, label=label)
    ax.axvline(
        fixed_time, color="grey", ls=":", lw=1.2, label=f"$t_\\delta+\\bar\\tau$ = {fixed_time:g} s"
    )
    for at, label in faults or []:
        ax.axvline(at, color="red", ls="--", lw=1.0, alpha=0.7)
        ax.annotate(
            label,
            (at, 1.0),
            xycoords=("data", "axes fraction"),
            rotation=90,
            va="top",
            ha="right",
            fontsize=7,
            color="red",
        )
    ax.set_xlabel("t (s)")
    ax.set_ylabel("$|\\hat x_i - x|$")
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8, ncol=3)  # "best" searches every point drawn: fewer drawn, cheaper
    return _done(fig, plt, path, tight=False)  # fixed margins: no measuring of the text


def plot_rate_tradeoff(
    path: Path | None,
    points: list[tuple[str, int, float, bool]],
    base: tuple[int, float],
    title: str = "",
    headless: bool = True,
) -> Any:
    """Payload bytes against the worst agent's steady-state RMS, one point per rate setting.

    Parameters
    ----------
    path : the PNG to write, or ``None`` to return the figure.
    points : ``(label, payload bytes, RMS, event-triggered)`` per setting.
    base : ``(bytes, RMS)`` of sending every sample; the target region (10x fewer bytes at
        no more than 1.5x the RMS) is shaded from it.
    title : the figure's title.
    headless : draw without a display.
    """
    if path is not None and not available():
        return None  # a report without matplotlib: no PNG (the caller says so)
    plt = _plt(headless)
    fig, ax = plt.subplots(figsize=(7.5, 4.5))
    b0, r0 = base
    ax.axhline(1.5 * r0, color="tab:green", ls=":", lw=1, label="1.5x the RMS of m = 1")
    ax.axvline(b0 / 10, color="tab:green", ls="--", lw=1, label="10x fewer bytes than m = 1")
    for event, marker, color, name in (
        (False, "o-", "tab:blue", "send_every = m"),
        (True, "s", "tab:orange", "event-triggered"),
    ):
        sel = [p for p in points if p[3] == event]
        if not sel:
            continue
        ax.plot([p[1] for p in sel], [p[2] for p in sel], marker, color=color, label=name)
        for lab, b, r, _ in sel:  # periodic labels above, event ones below
            off = (3, -11) if event else (3, 5)
            ax.annotate(lab, (b, r), textcoords="offset points", xytext=off, fontsize=7)
    xs = [p[1] for p in points if p[1] > 0]
    ax.set_xscale("log")
    lo = min(xs) / 2
    ax.set_xlim(lo, max(xs) * 2)
    ax.fill_between([lo, b0 / 10], 0, 1.5 * r0, color="tab:green", alpha=0.08, lw=0)
    ys = [p[2] for p in points]
    ax.set_ylim(0, max(max(ys), 1.5 * r0) * 1.15)
    ax.set_xlabel("payload bytes over the run (all edges)")
    ax.set_ylabel("worst agent's steady-state RMS")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7, loc="lower left")
    return _done(fig, plt, path)
