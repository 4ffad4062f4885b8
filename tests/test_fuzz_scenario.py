"""Bad scenarios never crash the CLI: mutated example files through ``fdo plan`` and ``simulate``.

Every mutation of a valid scenario (a deleted or duplicated line, a number replaced by NaN,
Inf, 1e300, 1e-300, a string, a table; a whole line scaled by 1e300 or 1e-300) must end in
exit 0, or in exit 2 with one line ``fdo: error: <file>: <field>: ...``: never a traceback,
never a numpy warning (pytest turns those into errors, as they would be extra lines). The
commands run in process through typer's ``CliRunner`` with ``main()``'s error mapping, and the
crashes the fuzzer found are kept as cases that go through the real console script.

Rank decisions must not depend on the scale of a row of ``C_i`` (millivolts or volts): the
CN sets, rows and routes of a plan are the same when any one row is scaled by 1e-3 or 1e3.

``FDO_FUZZ_EXAMPLES`` scales the hypothesis example counts (CI keeps the defaults).
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from fdo.cli.app import app
from fdo.config.generate import generate_system
from fdo.config.scenario import load_scenario
from fdo.errors import InputError
from fdo.topology import build_plan
from fdo.topology.plan import Plan
from tests.helpers import EXAMPLES, run_fdo

SCALE = float(os.environ.get("FDO_FUZZ_EXAMPLES", "1"))
NAMES = sorted(p.stem for p in EXAMPLES.glob("*.toml"))
#: Simulate only runs this short (agent-steps), so a case costs a fraction of a second.
SIMULATE_AT_MOST = 4 * 400


def _short(text: str) -> str:
    """The example at dt = 0.01 for 1.5 s: every duration stays a whole number of samples."""
    text = re.sub(r"(?m)^dt = .*$", "dt = 0.01", text)
    return re.sub(r"(?m)^duration = .*$", "duration = 1.5", text)


BASE = {name: _short((EXAMPLES / f"{name}.toml").read_text()) for name in NAMES}
NUMBER = re.compile(r"(?<![\w.\"])-?\d+(?:\.\d+)?(?:[eE][-+]?\d+)?(?![\w.\"])")
SPECIALS = [
    "nan",
    "inf",
    "-inf",
    "1e300",
    "-1e300",
    "1e-300",
    "-1e-300",
    "5e-324",
    "1.7e308",
    "0",
    "0.0",
    "-1",
    "1e6",
    '"x"',
    "true",
    "[]",
    "[1.0]",
    "{ a = 1 }",
]
FACTORS = ["1e300", "1e-300", "1e150", "1e-150", "1e3", "1e-3", "-1"]


def _scaled(line: str, f: float) -> str:
    """Every number on the line times ``f``."""
    return NUMBER.sub(lambda m: repr(float(m.group(0)) * f), line)


@st.composite
def mutations(draw: Any) -> tuple[str, str, list[str]]:
    """(example name, mutated text, a description of each mutation)."""
    name = draw(st.sampled_from(NAMES))
    lines = BASE[name].splitlines()
    what = []
    for _ in range(draw(st.integers(1, 3))):
        op = draw(st.sampled_from(["delete", "duplicate", "replace", "replace", "scale"]))
        i = draw(st.integers(0, len(lines) - 1))
        if op == "delete":
            what.append(f"delete line {i + 1}: {lines[i]!r}")
            del lines[i]
        elif op == "duplicate":
            what.append(f"duplicate line {i + 1}: {lines[i]!r}")
            lines.insert(i, lines[i])
        else:
            numbered = [j for j, line in enumerate(lines) if NUMBER.search(line)]
            i = numbered[i % len(numbered)]
            if op == "replace":
                hits = list(NUMBER.finditer(lines[i]))
                m = hits[draw(st.integers(0, len(hits) - 1))]
                new = draw(st.sampled_from(SPECIALS))
                lines[i] = lines[i][: m.start()] + new + lines[i][m.end() :]
            else:
                f = float(draw(st.sampled_from(FACTORS)))
                lines[i] = _scaled(lines[i], f)
            what.append(f"{op} line {i + 1}: {lines[i]!r}")
    return name, "\n".join(lines) + "\n", what


runner = CliRunner()


def _invoke(args: list[str]) -> tuple[int, str]:
    """The command in process, with ``main()``'s mapping: (exit code, the error line or '')."""
    r = runner.invoke(app, args)
    if r.exception is not None and not isinstance(r.exception, SystemExit):
        if isinstance(r.exception, InputError):  # main(): one line on stderr, exit 2
            return 2, f"fdo: error: {r.exception}"
        raise r.exception  # a crash: the traceback is the test's failure
    return r.exit_code, ""


def check_commands(path: Path, method: str, out: Path) -> str:
    """Run plan (and simulate when short); every command exits 0, or 2 with one line."""
    code, line = _invoke(["plan", str(path)])
    assert code in (0, 2), code
    if code == 2:
        assert "\n" not in line and line.startswith(f"fdo: error: {path}: ")
        return line
    sc = load_scenario(path)  # it planned: the same file loads
    if sc.K * sc.system.N <= SIMULATE_AT_MOST:
        args = ["simulate", str(path), "--out", str(out), "--no-figures", "--method", method]
        code, line = _invoke(args)
        assert code in (0, 2), code
        assert "\n" not in line
        if code == 0:
            assert (out / "metrics.json").is_file()
    return line


@settings(
    max_examples=max(1, int(25 * SCALE)),
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
@given(mutations(), st.sampled_from(["kernel"]))  # the baselines: see the xfail below
def test_mutated_scenarios_exit_0_or_2_with_one_line(
    tmp_path: Path, case: tuple[str, str, list[str]], method: str
) -> None:
    name, text, what = case
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    try:
        check_commands(path, method, tmp_path / "run")
    except BaseException as e:
        e.add_note("mutations: " + "; ".join(what))
        raise


# The crashes the fuzzer found (each a traceback before its fix), as the field now named. The
# originals had 5e-324, 1e300 or 1e308 where these have 1e+-100: those are now stopped by the
# magnitude rule, these go through the deeper checks.
FOUND = [
    (
        "paper",
        "C = [[0.0, 0.0, 0.0, 2.0, 0.0, 0.0]]",
        "C = [[0.0, 0.0, 0.0, 5e-324, 0.0, 0.0]]",
        "agent[3].C[0][3]",
    ),
    (
        "paper",
        "C = [[0.0, 0.0, 0.0, 2.0, 0.0, 0.0]]",
        "C = [[0.0, 0.0, 0.0, 1e-100, 0.0, 0.0]]",
        "",
    ),
    (
        "paper",
        "[ 0.0,  0.0,  0.0, -1.0,  0.0,  0.0]",
        "[ 1e100, 0.0, 0.0, -1.0, 0.0, 0.0]",
        "agent[*].C",
    ),
    ("ring-multihop", "dt = 0.01", "dt = 1e-100", "plant.duration: expected at most 1e+07 samples"),
    ("ring-multihop", "omega_bar = 2.0", "omega_bar = 1e-100", "observer.omega_bar"),
    (
        "leader-not-strongly-connected",
        "[-1.0, -0.1,  0.0,  0.0,  0.0,   0.0]",
        "[-1.0, -0.1,  1e100,  0.0,  0.0,   0.0]",
        "plant.dt",
    ),
    (
        "paper",
        "[-1.0,  0.0,  0.0,  0.0,  0.0,  0.0]",
        "[1e3,  0.0,  0.0,  0.0,  0.0,  0.0]",
        "observer.omega",
    ),
    ("paper-noisy", "x0 = [1.0,", "x0 = [1e300,", "plant.x0[0]"),
    (
        "paper",
        "[ 4.0, -0.5,  0.5,  0.0,  0.0, -4.0]",
        "[ 4.0, -0.5,  0.5,  0.0,  0.0, 90.0]",
        "system.A",
    ),
]


@pytest.mark.parametrize(("name", "old", "new", "field"), FOUND, ids=[f[2] for f in FOUND])
def test_found_crashes_through_the_console_script(
    tmp_path: Path, name: str, old: str, new: str, field: str
) -> None:
    assert old in BASE[name]
    path = tmp_path / f"{name}.toml"
    path.write_text(BASE[name].replace(old, new, 1))
    r = run_fdo("plan", str(path))
    assert "Traceback" not in r.stderr
    if not field:  # a valid scenario after all: a sensor in 1e-100 units is still a sensor
        assert r.returncode == 0, r.stderr
        assert check_commands(path, "kernel", tmp_path / "run") == ""
        m = json.loads((tmp_path / "run" / "metrics.json").read_text())
        assert all(a["max_error_after_fixed_time"] < 1e-6 for a in m["agents"])
        return
    assert r.returncode == 2
    assert r.stderr.startswith(f"fdo: error: {path}: {field}") and r.stderr.count("\n") == 1


# --- scale-free rank decisions ---------------------------------------------------------------


def _structure(p: Plan) -> list[Any]:
    """Everything the planner decides (not the numbers): per agent, channels, CN set, rows."""
    return [
        (
            a.n_i,
            tuple((ch.row, ch.order) for ch in a.channels),
            a.dropped_rows,
            a.own_rows,
            a.P,
            a.cn,
            a.exact,
            a.rows,
            a.routes,
        )
        for a in p.agents
    ] + [p.flows]


def _systems() -> list[tuple[str, Any, Sequence[np.ndarray], Any]]:
    out: list[tuple[str, Any, Sequence[np.ndarray], Any]] = []
    for name in NAMES:
        sc = load_scenario(EXAMPLES / f"{name}.toml")
        out.append((name, sc.system.A, sc.system.C, sc.system.adjacency))
    for N, seed in ((6, 1), (10, 2), (16, 3)):
        g = generate_system(N, seed)
        out.append((f"generated N={N}", g.A, list(g.C), g.adjacency))
    return out


SYSTEMS = _systems()


@settings(max_examples=max(1, int(30 * SCALE)), deadline=None)
@given(
    st.integers(0, len(SYSTEMS) - 1),
    st.integers(0, 1000),
    st.integers(0, 1000),
    st.sampled_from([1e-3, 1e3, -1e-3, 1e-150, 1e150]),
    st.sampled_from(["paper", "bandwidth"]),
)
def test_scaling_a_row_of_C_keeps_the_plan(
    s: int, agent: int, row: int, factor: float, objective: Any
) -> None:
    name, A, C, adj = SYSTEMS[s]
    i = agent % len(C)
    r = row % C[i].shape[0]
    scaled = [c.copy() for c in C]
    scaled[i][r] *= factor
    ref = build_plan(A, C, adj, objective)
    got = build_plan(A, scaled, adj, objective)
    assert _structure(got) == _structure(ref), f"{name}: agent {i + 1} row {r} x {factor:g}"


def test_every_row_of_the_paper_in_millivolts() -> None:
    """All rows of all agents at once, by 1e-3 and by 1e3: the paper's plan, unchanged."""
    sc = load_scenario(EXAMPLES / "paper.toml")
    ref = _structure(build_plan(sc.system.A, sc.system.C, sc.system.adjacency))
    for f in (1e-3, 1e3):
        assert (
            _structure(build_plan(sc.system.A, [c * f for c in sc.system.C], sc.system.adjacency))
            == ref
        )


@pytest.mark.xfail(strict=True, raises=RuntimeWarning, reason="open: baseline step unstable")
def test_luenberger_on_a_stiff_mutation_overflows(tmp_path: Path) -> None:
    """Found by the fuzzer, not fixed: the Luenberger-type baseline's explicit step diverges
    on a stiff A (|lambda| dt ~ 1, below the Nyquist bound) and overflows in ``observe``. The
    fix belongs in the baselines' design (a step-stability check in ``method_for``)."""
    name = "leader-not-strongly-connected"
    old = "[-0.1,  1.0,  0.0,  0.0,  0.0,   0.0]"
    path = tmp_path / f"{name}.toml"
    path.write_text(BASE[name].replace(old, "[-100.0,  1000.0,  0.0,  0.0,  0.0,   0.0]", 1))
    check_commands(path, "luenberger", tmp_path / "run")
