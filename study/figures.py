"""PNG figures of a run: states against estimates, and error norms on a log axis."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from fdo.topology.observability import Array

#: Why a run directory has no figures when matplotlib is absent (the container image).
NO_MATPLOTLIB = "skipped: matplotlib is not installed (pip install 'fdo[figures]')"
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
    import matplotlib

    if headless:  # writing files: no display needed; a notebook keeps its own backend
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _done(fig: Any, plt: Any, path: Path | None) -> Any:
    """Save and close the figure when writing a file; else hand it to the caller."""
    fig.tight_layout()
    if path is None:
        return fig
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return None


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

    Writes ``path`` (PNG); with ``path=None`` returns the matplotlib Figure instead.
    """
    plt = _plt(path is not None)
    n = x.shape[1]
    cols = 2 if n > 1 else 1
    rows = (n + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(10, 2.2 * rows), sharex=True, squeeze=False)
    show = agents if agents is not None else list(range(1, xhat.shape[0] + 1))
    s = _stride(t.size)  # a panel is about 450 pixels wide
    ts = t[::s]
    for j in range(n):
        ax = axes[j // cols][j % cols]
        ax.plot(ts, x[::s, j], color="black", lw=2.0, label="true")
        for i in show:
            ax.plot(ts, xhat[i - 1, ::s, j], lw=1.0, ls="--", label=f"agent {i}")
        ax.axvline(fixed_time, color="grey", ls=":", lw=1)
        ax.set_ylabel(f"$x_{j + 1}$")
        lo, hi = np.nanmin(x[:, j]), np.nanmax(x[:, j])
        pad = 0.5 * max(hi - lo, 1e-3)
        ax.set_ylim(lo - pad, hi + pad)
    for ax in axes[-1]:
        ax.set_xlabel("t (s)")
    for j in range(n, rows * cols):
        axes[j // cols][j % cols].axis("off")
    axes[0][0].legend(fontsize=7, ncol=2)
    fig.suptitle(title)
    return _done(fig, plt, path)


def plot_errors(
    path: Path | None,
    t: Array,
    curves: dict[str, Array],
    fixed_time: float,
    title: str,
) -> Any:
    """Error norms (one curve per label) on a log axis, with ``t_delta + tau_bar`` marked.

    Writes ``path`` (PNG); with ``path=None`` returns the matplotlib Figure instead.
    """
    plt = _plt(path is not None)
    fig, ax = plt.subplots(figsize=(10, 4))
    for label, e in curves.items():
        ax.semilogy(*_peaks(t, np.maximum(e, 1e-16)), lw=1.0, label=label)
    ax.axvline(
        fixed_time, color="grey", ls=":", lw=1.2, label=f"$t_\\delta+\\bar\\tau$ = {fixed_time:g} s"
    )
    ax.set_xlabel("t (s)")
    ax.set_ylabel("$|\\hat x_i - x|$")
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8, ncol=3)  # "best" searches every point drawn: fewer drawn, cheaper
    return _done(fig, plt, path)
