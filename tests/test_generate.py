"""Generated scenarios: valid, runnable-sized, reproducible (config/generate.py, fdo generate)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import typer
from scipy.sparse.csgraph import connected_components
from typer.testing import CliRunner

from fdo.cli.generate import generate_cmd
from fdo.config.design import design
from fdo.config.generate import generate_scenario, generate_system
from fdo.config.scenario import load_scenario
from fdo.errors import InputError

CASES = [(2, 0), (3, 1), (5, 0), (8, 0), (8, 1), (16, 0), (16, 3), (25, 2), (33, 7)]


def _order(A: np.ndarray, c: np.ndarray) -> int:
    """Observability order of one output row, from the Krylov matrix (independent of topology)."""
    n = A.shape[0]
    O = np.vstack([c @ np.linalg.matrix_power(A, p) for p in range(n)])
    return int(np.linalg.matrix_rank(O, tol=1e-9 * max(1.0, float(np.linalg.norm(O, 2)))))


@pytest.fixture(scope="module")
def generated(tmp_path_factory: pytest.TempPathFactory) -> dict[tuple[int, int], Path]:
    out = {}
    for N, seed in CASES:
        p = tmp_path_factory.mktemp("gen") / f"g{N}-{seed}.toml"
        p.write_text(generate_scenario(N, seed))
        out[(N, seed)] = p
    return out


@pytest.mark.parametrize(("N", "seed"), CASES)
def test_generated_scenario_loads_plans_and_has_the_promised_shape(
    generated: dict[tuple[int, int], Path], N: int, seed: int
) -> None:
    sc = load_scenario(generated[(N, seed)])
    assert sc.warnings == []  # in particular no two agents share a C_i
    assert sc.system.N == N
    assert sc.system.n == max(2, N // 2) and abs(sc.system.n - N / 2) <= 1
    # Each agent sees one or two states, one state per output row.
    for Ci in sc.system.C:
        assert 1 <= Ci.shape[0] <= 2
        assert all(np.count_nonzero(row) == 1 for row in Ci)
        assert 1 <= np.count_nonzero(Ci.any(axis=0)) <= 2
    # Every output channel is of order <= 4, and the observer's omega covers the largest.
    orders = [_order(sc.system.A, row) for Ci in sc.system.C for row in Ci]
    assert max(orders) <= 4
    assert sc.system.omega[0] == tuple(float(h) for h in range(1, max(orders) + 1))
    assert sc.system.omega_bar[0] == 2.0 and sc.system.t_delta == 1.0 and sc.system.dt == 0.001
    # A stable, lightly damped plant.
    re = np.linalg.eigvals(sc.system.A).real
    assert np.all(re < 0) and np.all(re >= -1.5)
    # Strongly connected, out-degree 2-3 counting the Hamiltonian cycle (at most N - 1).
    n_comp, _ = connected_components(sc.system.adjacency, directed=True, connection="strong")
    assert n_comp == 1
    out_deg = sc.system.adjacency.sum(axis=1)
    assert np.all(out_deg >= min(2, N - 1)) and np.all(out_deg <= min(3, N - 1))
    assert np.all(np.diag(sc.system.adjacency) == 0)
    # Both objectives plan, and every route fits tau_bar = longest route x 20 ms, in dt.
    paper = design(sc, "paper")
    bandwidth = design(sc, "bandwidth")
    hops = max((len(f.route) - 1 for f in paper.flows), default=0)
    assert sc.system.tau_bar == pytest.approx(
        math.ceil(round(hops * 0.020 / sc.system.dt, 6)) * sc.system.dt
    )
    assert max((len(f.route) - 1 for f in bandwidth.flows), default=0) <= hops
    assert sc.x0.shape == (sc.system.n,) and np.all(np.abs(sc.x0) <= 1.0)


def test_small_generated_systems_have_exact_cn_sets(
    generated: dict[tuple[int, int], Path],
) -> None:
    # The sizes that are run as swarms stay within the exhaustive search's budget.
    for N, seed in CASES:
        if N <= 25:
            plan = design(load_scenario(generated[(N, seed)]))
            assert all(a.exact for a in plan.agents), (N, seed)


def test_couplings_are_acyclic_and_one_level_deep() -> None:
    for seed in range(5):
        g = generate_system(40, seed)
        for b, blk in enumerate(g.blocks):
            others = [p for p, other in enumerate(g.blocks) if p != b]
            rows = slice(blk.start, blk.start + blk.size)
            drivers = [
                p
                for p in others
                if np.any(g.A[rows, g.blocks[p].start : g.blocks[p].start + g.blocks[p].size])
            ]
            assert drivers == ([] if blk.parent is None else [blk.parent])
            if blk.parent is not None:
                assert g.blocks[blk.parent].parent is None


def test_same_seed_same_text_other_seed_other_text() -> None:
    a = generate_scenario(12, 4)
    assert generate_scenario(12, 4) == a
    assert generate_scenario(12, 5) != a
    assert generate_scenario(12, 4, duration=7.0) != a


def test_bad_arguments_are_refused() -> None:
    with pytest.raises(ValueError, match="N: expected at least 2"):
        generate_scenario(1)
    with pytest.raises(ValueError, match="seed"):
        generate_scenario(4, -1)
    with pytest.raises(ValueError, match="duration"):
        generate_scenario(4, duration=0.5)


def _app() -> typer.Typer:
    app = typer.Typer()
    app.command()(generate_cmd)
    return app


def test_generate_command_writes_or_prints_the_same_text(tmp_path: Path) -> None:
    out = tmp_path / "g.toml"
    r = CliRunner().invoke(_app(), ["6", "--seed", "2", "--duration", "3", "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert out.read_text() == generate_scenario(6, 2, duration=3.0)
    r = CliRunner().invoke(_app(), ["6", "--seed", "2", "--duration", "3"])
    assert r.exit_code == 0
    assert r.stdout == generate_scenario(6, 2, duration=3.0)
    assert load_scenario(out).duration == 3.0


def test_generate_command_reports_bad_input_as_input_error() -> None:
    r = CliRunner().invoke(_app(), ["1"])
    assert isinstance(r.exception, InputError)
    assert r.exception.field == "N"
