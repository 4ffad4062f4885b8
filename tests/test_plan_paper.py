"""The paper's Section V example: the numbers Algorithm 1 must give, through the real CLI."""

from __future__ import annotations

import json

import numpy as np

from fdo.config.design import design
from fdo.config.scenario import load_scenario
from fdo.topology import obsv, read_plan
from tests.helpers import example, run_fdo


def test_paper_numbers_in_process() -> None:
    sc = load_scenario(example("paper"))
    p = design(sc)
    assert [a.n_i for a in p.agents] == [2, 5, 1, 5]
    assert [list(a.cn) for a in p.agents] == [[2], [3], [2], [1]]
    assert [a.P for a in p.agents] == [1, 1, 1, 1]
    assert all(a.exact for a in p.agents)
    assert [a.inflow_floats for a in p.agents] == [4, 1, 5, 1]
    assert p.proposed_floats_per_sample == 11
    assert p.luenberger_floats_per_sample == 36
    # n_i is the rank of obsv(A, C_i), computed independently here.
    for a, Ci in zip(p.agents, sc.system.C, strict=True):
        assert a.n_i == np.linalg.matrix_rank(obsv(sc.system.A, Ci))
    # Agent 1's two rows are each an order-1 channel; agent 4 has one order-5 channel
    # (its second row is twice the first, so it is dropped).
    assert [ch.order for ch in p.agent(1).channels] == [1, 1]
    assert [ch.order for ch in p.agent(4).channels] == [5]
    assert p.agent(4).dropped_rows == (1,)


def test_paper_every_M_is_square_and_invertible() -> None:
    sc = load_scenario(example("paper"))
    for a in design(sc).agents:
        assert a.M.shape == (6, 6)
        assert np.linalg.matrix_rank(a.M) == 6
        # The definition, ||M||_2 ||M^-1||_2 (not the code's np.linalg.cond); the inverse costs
        # about cond * eps of relative accuracy.
        by_def = np.linalg.norm(a.M, 2) * np.linalg.norm(np.linalg.inv(a.M), 2)
        assert abs(a.cond_M - by_def) <= max(1e-9, 1e-13 * a.cond_M) * a.cond_M


def test_canonical_coordinates_follow_the_companion_dynamics() -> None:
    # z = T_alpha x obeys z' = A_z z and y = z_0, i.e. T_alpha A = A_z T_alpha, c = T_alpha[0].
    sc = load_scenario(example("paper"))
    for a in design(sc).agents:
        for ch in a.channels:
            np.testing.assert_allclose(ch.T_alpha @ sc.system.A, ch.A_z @ ch.T_alpha, atol=1e-9)
            np.testing.assert_allclose(ch.T_alpha[0], ch.c)


def test_plan_json_cli(tmp_path) -> None:
    out = tmp_path / "plan.json"
    r = run_fdo("plan", str(example("paper")), "--json", "--out", str(out))
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)  # only JSON on stdout
    assert d["n"] == 6 and d["objective"] == "paper"
    assert d["totals"]["proposed_floats_per_sample"] == 11
    assert d["totals"]["luenberger_floats_per_sample"] == 36
    ag = {a["id"]: a for a in d["agents"]}
    assert ag[1]["cn"] == [2] and ag[1]["routes"] == {"2": [2, 1]}
    assert len(ag[1]["rows"]["2"]) == 4
    assert {(e["src"], e["dst"]): e["floats_per_sample"] for e in d["edges"]} == {
        (1, 3): 0,
        (1, 4): 1,
        (2, 1): 4,
        (2, 3): 5,
        (3, 2): 1,
        (4, 1): 0,
    }
    for a in d["agents"]:
        assert set(a) >= {"id", "n_i", "P", "cn", "exact", "rows", "routes", "inflow_floats"}
    # The plan file round-trips to the very same matrices.
    plan, raw = read_plan(out)
    assert raw["scenario"]["name"] == "paper-section-v"
    fresh = design(load_scenario(example("paper")))
    for a, b in zip(plan.agents, fresh.agents, strict=True):
        assert np.array_equal(a.M, b.M)


def test_plan_table_cli() -> None:
    r = run_fdo("plan", str(example("paper")))
    assert r.returncode == 0, r.stderr
    assert "11/36" in r.stdout
    assert "Luenberger-type" in r.stdout


def test_bandwidth_objective_cli() -> None:
    r = run_fdo("plan", str(example("ring-multihop")), "--objective", "bandwidth", "--json")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    paper = d["comparison"]["paper"]
    # The paper rule sends agent 3's four rows to agent 2 over 3->4->1->2 (1 and 4 relay rows
    # they do not use). Jointly, 2 takes the two of 3's rows that 1 uses anyway plus two of
    # 1's own: every relay uses what it forwards, so the total is the inflow bound
    # sum_i (n - n_i) = 4 + 4 + 2 + 4 = 14.
    assert d["totals"]["proposed_floats_per_sample"] == 14
    assert d["totals"]["inflow_bound_floats_per_sample"] == 14
    assert paper["proposed_floats_per_sample"] == 16
    assert all(a["exact"] for a in d["agents"])  # bound met: proven optimal
