"""The run figures: one estimate curve per agent and state, named in the legend, whatever the
number of agents (one collection per panel, a legend under the panels when it is long)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("matplotlib")

from fdo.study.figures import PANEL_LEGEND, plot_states


def _run(N: int, n: int, K: int = 50) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t = np.arange(K) * 0.01
    x = np.stack([np.sin(t + j) for j in range(n)], axis=1)
    xhat = np.stack([x + 0.01 * i for i in range(1, N + 1)])
    return t, x, xhat


@pytest.mark.parametrize("N", [3, PANEL_LEGEND + 3])
def test_every_agent_drawn_and_named(N: int) -> None:
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection
    from matplotlib.colors import to_rgb

    n = 11  # two-digit state names
    t, x, xhat = _run(N, n)
    fig = plot_states(None, t, x, xhat, 0.2, "title")
    try:
        panels = [ax for ax in fig.axes if ax.get_ylabel()]
        assert [ax.get_ylabel() for ax in panels] == [f"$x_{{{j}}}$" for j in range(1, n + 1)]
        for j, ax in enumerate(panels):
            (lines,) = [c for c in ax.collections if isinstance(c, LineCollection)]
            segs = lines.get_segments()
            assert len(segs) == N  # one curve per agent, each agent's own values
            for i, seg in enumerate(segs):
                np.testing.assert_array_equal(seg[:, 1], xhat[i, :, j])
        below = N + 1 > PANEL_LEGEND
        assert len(fig.legends) == int(below)  # a long legend under the panels, else in one
        legends = fig.legends if below else [panels[0].get_legend()]
        (legend,) = legends
        names = [tx.get_text() for tx in legend.get_texts()]
        assert names == ["true"] + [f"agent {i}" for i in range(1, N + 1)]
        # Same colour for an agent's curve and its legend entry.
        colours = np.asarray(lines.get_colors())[:, :3]
        for i, h in enumerate(legend.legend_handles[1:]):
            assert np.allclose(colours[i % len(colours)], to_rgb(h.get_color()))
    finally:
        plt.close(fig)
