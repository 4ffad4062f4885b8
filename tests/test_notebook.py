"""What a notebook shows: ``dir(fdo)`` lists the public names; results print short and render
as HTML tables."""

from __future__ import annotations

import re
import subprocess
import sys
from html.parser import HTMLParser

import numpy as np
import pytest

import fdo
from fdo.engine.record import AgentRecord, RunRecord
from fdo.study.metrics import RunMetrics
from tests.helpers import ROOT, example


class _Cells(HTMLParser):
    """The text of every ``<td>``, row by row, and the caption."""

    def __init__(self) -> None:
        super().__init__()
        self.rows: list[list[str]] = []
        self.caption = ""
        self._in: str | None = None

    def handle_starttag(self, tag: str, attrs: object) -> None:
        if tag == "tr":
            self.rows.append([])
        if tag in ("td", "caption"):
            self._in = tag
            if tag == "td":
                self.rows[-1].append("")

    def handle_endtag(self, tag: str) -> None:
        self._in = None

    def handle_data(self, data: str) -> None:
        if self._in == "td":
            self.rows[-1][-1] += data
        elif self._in == "caption":
            self.caption += data


def _cells(html: str) -> _Cells:
    p = _Cells()
    p.feed(html)
    return p


def test_dir_lists_the_public_names_only() -> None:
    names = dir(fdo)
    assert names == sorted(fdo.__all__)
    for public in ("load_scenario", "design", "simulate", "Run", "InputError", "RunError"):
        assert public in names
    for private in ("Any", "TYPE_CHECKING", "compiled"):
        assert private not in names
    for name in fdo.__all__:  # every listed name resolves
        assert getattr(fdo, name) is not None


def test_the_api_is_not_imported_until_used() -> None:
    # dir() must not pull in numpy and the engine: a node process imports fdo too.
    code = "import sys, fdo; dir(fdo); print('fdo.api' in sys.modules)"
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True
    )
    assert out.stdout.strip() == "False"


@pytest.fixture(scope="module")
def run() -> fdo.Run:
    return fdo.simulate(example("paper"), duration=3.0)


def _max_after(run: fdo.Run, i: int) -> float:
    # independently of the metrics: the norm of the error from the first sample at or after
    # t_delta + tau_bar on
    sc = run.scenario
    e = np.linalg.norm(run.xhat[i] - run.x, axis=1)
    return float(np.nanmax(e[run.t >= sc.system.t_delta + sc.system.tau_bar - 1e-9]))


def _rms(run: fdo.Run, i: int, a: float, b: float) -> float:
    sel = (run.t >= a - 1e-9) & (run.t < b - 1e-9)
    return float(np.sqrt(np.mean((run.xhat[i][sel] - run.x[sel]) ** 2)))


def test_metrics_repr_is_one_short_line(run: fdo.Run) -> None:
    m = run.steady(1.5, 3.0)
    text = repr(m)
    assert "\n" not in text and len(text) < 300
    assert text.startswith("RunMetrics(paper")
    worst = max(_max_after(run, i) for i in range(4))
    assert f"{worst:.3g}" in text
    worst_rms = max(_rms(run, i, 1.5, 3.0) for i in range(4))
    assert f"{worst_rms:.3g}" in text
    assert "[1.5, 3) s" in text
    assert repr(m.agent(2)).startswith("AgentMetrics(agent 2:")
    assert f"{_max_after(run, 1):.3g}" in repr(m.agent(2))


def test_run_repr_is_its_metrics_in_one_line(run: fdo.Run) -> None:
    text = repr(run)
    assert text == f"Run({run.metrics!r})"
    assert "\n" not in text and len(text) < 320
    assert run._repr_html_() == run.metrics._repr_html_()


def test_metrics_html_is_a_table_of_agents(run: fdo.Run) -> None:
    m = run.steady(1.5, 3.0)
    t = _cells(m._repr_html_())
    body = [r for r in t.rows if r]  # the header row has <th> cells only
    assert [r[0] for r in body] == ["1", "2", "3", "4", "centralised Kalman (model-matched)"]
    for i, row in enumerate(body[:4]):
        assert row[1] == f"{_max_after(run, i):.3g}"
        assert row[3] == f"{_rms(run, i, 1.5, 3.0):.3g}"
        assert row[4] == str(run.record.agents[i].messages_received)
    assert "steady-state window [1.5, 3) s" in t.caption
    one = _cells(m.agent(1)._repr_html_())
    assert [r for r in one.rows if r] == [body[0]]


def test_record_repr_and_html(run: fdo.Run) -> None:
    rec = run.record
    assert isinstance(rec, RunRecord)
    assert repr(rec) == (
        f"RunRecord(kernel, 4 agents, {run.t.size} samples of n = 6, 0-{run.t[-1]:g} s, "
        f"{len(rec.edges)} edges)"
    )
    rows = [r for r in _cells(rec._repr_html_()).rows if r]
    assert [int(r[0]) for r in rows] == [1, 2, 3, 4]
    assert [int(r[1]) for r in rows] == [a.messages_received for a in rec.agents]
    a = rec.agents[0]
    assert isinstance(a, AgentRecord)
    assert re.fullmatch(
        rf"AgentRecord\(agent 1: {a.messages_received} messages, {a.floats_received} floats "
        r"received, 0 bad, 0 late, \d+ relayed\)",
        repr(a),
    )


def test_html_escapes_names() -> None:
    m = RunMetrics.from_dict(
        {
            **_minimal_metrics(),
            "scenario": {"name": "<b>x</b>"},
        }
    )
    html = m._repr_html_()
    assert "<b>" not in html and "&lt;b&gt;x&lt;/b&gt;" in html
    assert "none" in repr(m)  # an agent without estimates after the fixed time


def _minimal_metrics() -> dict[str, object]:
    return {
        "method": "kernel",
        "engine": "simulate",
        "fixed_time": 1.0,
        "t_delta": 1.0,
        "tau_bar": 0.0,
        "dt": 0.01,
        "duration": 1.0,
        "samples": 101,
        "n": 1,
        "N": 1,
        "convergence_threshold": 1e-6,
        "steady_window": [0.5, 1.0],
        "agents": [
            {
                "id": 1,
                "messages_received": 0,
                "floats_received": 0,
                "bad_messages": 0,
                "stale_estimates": 0,
                "late_messages": 0,
                "relayed": 0,
                "deadline_misses": 0,
                "max_error_after_fixed_time": None,
                "missing_after_fixed_time": 1,
                "convergence_time": None,
                "first_estimate_time": None,
                "rms_steady": None,
            }
        ],
        "edges": [],
        "wall_seconds": 0.0,
    }
