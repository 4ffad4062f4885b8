"""Every invalid scenario gets one clear line naming the file and field, and exit code 2."""

from __future__ import annotations

from pathlib import Path

import pytest

from fdo.config.scenario import load_scenario
from fdo.errors import InputError
from tests.helpers import example, run_fdo

PAPER = example("paper").read_text()
A_BLOCK = PAPER[PAPER.index("A = [") : PAPER.index("]\n\n[[agent]]") + 1]

# (replace this, with that, the message must contain)
CASES = [
    ("A = [", "A = [[", "malformed TOML"),
    (
        "t_delta = 1.0",
        't_delta = 1.0\nreconstruction = "fixed"',
        "observer.reconstruction: expected one of fresh, fixed-lag, found string 'fixed'",
    ),
    ("[plant]\ndt", "[plan]\nfuse = 1\n\n[plant]\ndt", "plan.fuse: expected true or false"),
    (
        "omega_bar = 2.0",
        "omega_barr = 2.0",
        "observer.omega_barr: unknown key (did you mean 'omega_bar'?)",
    ),
    ("[plant]\ndt", "[plant]\nseeed = 3\ndt", "plant.seeed: unknown key (did you mean 'seed'?)"),
    (
        A_BLOCK,
        "A = [[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]",
        "system.A: expected a square matrix, found 2x3",
    ),
    (A_BLOCK, "A = [[1.0, 2.0], [3.0]]", "system.A: expected rows of one non-zero length"),
    (
        "C = [[0.0, 0.0, 0.0, 2.0, 0.0, 0.0]]",
        "C = [[0.0, 0.0, 0.0, 2.0, 0.0]]",
        "agent[3].C: expected 6 columns (A is 6x6), found 5",
    ),
    ("C = [[0.0, 0.0, 0.0, 2.0, 0.0, 0.0]]", "C = []", "agent[3].C: expected a matrix"),
    (
        "C = [[0.0, 0.0, 0.0, 2.0, 0.0, 0.0]]",
        "C = [[0.0, 0.0, 0.0, 0.0, 0.0, 0.0]]",
        "agent[3].C: expected a non-zero matrix, found all zeros",
    ),
    ("  [1, 0, 0, 0],\n]", "]", "graph.adjacency: expected 4x4 (one row per agent), found 3x4"),
    ("  [0, 1, 0, 0],\n", "  [0, 2, 0, 0],\n", "graph.adjacency[2][1]: expected 0 or 1, found 2.0"),
    ("  [0, 1, 0, 0],\n", "  [0, 1, 1, 0],\n", "graph.adjacency[2][2]: expected 0 on the diagonal"),
    ("x0 = [1.0,", "x0 = [nan,", "plant.x0[0]: expected a finite number, found nan"),
    (
        "[-1.0,  0.0,  0.0",
        "[-inf,  0.0,  0.0",
        "system.A[0][0]: expected a finite number, found -inf",
    ),
    ("dt = 0.001", "dt = 0.0", "plant.dt: expected a number > 0, found 0.0"),
    ("duration = 5.0", "duration = -5.0", "plant.duration: expected a number > 0"),
    ("t_delta = 1.0", "t_delta = 0.0", "observer.t_delta: expected a number > 0"),
    ("\ntau_bar = 0.27", "\ntau_bar = -0.27", "network.tau_bar: expected a number >= 0"),
    (
        "t_delta = 1.0",
        "t_delta = 1.0005",
        "observer.t_delta: expected a whole multiple of plant.dt = 0.001, found 1.0005 = 1000.5 dt",
    ),
    (
        "\ntau_bar = 0.27",
        "\ntau_bar = 0.2705",
        "network.tau_bar: expected a whole multiple of plant.dt",
    ),
    (
        "omega = [1.0, 2.0, 3.0, 4.0, 5.0]",
        "omega = [1.0, 2.0, 3.0, 4.0]",
        "observer.omega: expected at least 5 values (the largest channel order uses 5), found 4",
    ),
    (
        "omega = [1.0, 2.0, 3.0, 4.0, 5.0]",
        "omega = [1.0, 2.0, 0.0, 4.0, 5.0]",
        "observer.omega[2]: expected a number > 0, found 0.0",
    ),
    (
        "omega = [1.0, 2.0, 3.0, 4.0, 5.0]",
        "omega = [1.0, 2.0, 3.0, 3.0, 5.0]",
        "observer.omega: expected distinct values",
    ),
    (
        "omega_bar = 2.0",
        'omega_bar = "two"',
        "observer.omega_bar: expected a number, found string 'two'",
    ),
    (
        'delay = { profile = "constant", value = 0.27 }',
        'delay = { profile = "gaussian" }',
        "network.delay.profile: expected one of constant, uniform, sine, random_walk, trace",
    ),
    (
        'delay = { profile = "constant", value = 0.27 }',
        'delay = { profile = "uniform", low = 0.2, high = 0.1 }',
        "network.delay.high: expected >= low (0.2), found 0.1",
    ),
    (
        'delay = { profile = "constant", value = 0.27 }',
        'delay = { profile = "trace", file = "nope.csv" }',
        "network.delay",
    ),
    (
        "[plant]",
        "[[network.edge]]\nsrc = 1\ndst = 2\n\n[plant]",
        "network.edge[1]: expected an edge of graph.adjacency, found 1 -> 2, which is not one",
    ),
    (
        "[plant]",
        "[[network.edge]]\nsrc = 1\ndst = 3\nloss = 1.5\n\n[plant]",
        "network.edge[1].loss: expected a probability in [0, 1), found 1.5",
    ),
    (
        'delay = { profile = "constant", value = 0.27 }',
        'delay = { profile = "constant", value = 0.27 }\nburst = 0',
        "network.burst: expected a whole number of samples in 1..10000000, found 0",
    ),
    (
        "[plant]",
        "[[network.edge]]\nsrc = 1\ndst = 3\nburst = -3\n\n[plant]",
        "network.edge[1].burst: expected a whole number of samples in 1..10000000, found -3",
    ),
    # [[fault]] tables (config/faults.py)
    (
        "[plant]",
        '[[fault]]\nat = 1.0\naction = "explode"\ntarget = "agent 2"\n\n[plant]',
        "fault[1].action: expected one of kill, stop, cont, restart, found 'explode'",
    ),
    (
        "[plant]",
        '[[fault]]\nat = 1.0\naction = "kill"\ntarget = "agent 9"\n\n[plant]',
        'fault[1].target: expected "agent N" with N in 1..4, or one of plant, recorder, router',
    ),
    (
        "[plant]",
        '[[fault]]\nat = 9.0\naction = "kill"\ntarget = "agent 2"\n\n[plant]',
        "fault[1].at: expected a time in (0, plant.duration = 5), found 9",
    ),
    (
        "[plant]",
        '[[fault]]\nat = 1.0005\naction = "kill"\ntarget = "agent 2"\n\n[plant]',
        "fault[1].at: expected a whole multiple of plant.dt = 0.001",
    ),
    (
        "[plant]",
        '[[fault]]\nat = 1.0\naction = "cont"\ntarget = "agent 2"\n\n[plant]',
        "fault[1].action: expected an action that fits agent 2 being up at 1 s, found 'cont'",
    ),
    (
        "[plant]",
        '[[fault]]\nat = 2.0\naction = "kill"\ntarget = "agent 2"\n\n'
        '[[fault]]\nat = 1.0\naction = "kill"\ntarget = "plant"\n\n[plant]',
        "fault[1].action: expected no fault after the plant is gone",
    ),
    (
        "[plant]",
        '[[fault]]\nat = 1.0\naction = "kill"\n\n[plant]',
        "fault[1].target: expected this key to be present, found nothing",
    ),
    (
        "[plant]",
        '[[fault]]\nwhen = 1.0\nat = 1.0\naction = "kill"\ntarget = "plant"\n\n[plant]',
        "fault[1].when: unknown key",
    ),
    (
        "[plant]",
        '[[fault]]\nat = "soon"\naction = "kill"\ntarget = "plant"\n\n[plant]',
        "fault[1].at: expected a number, found string 'soon'",
    ),
]


@pytest.mark.parametrize(("old", "new", "expected"), CASES, ids=[c[2][:40] for c in CASES])
def test_invalid_scenario(tmp_path: Path, old: str, new: str, expected: str) -> None:
    assert old in PAPER
    path = tmp_path / "bad.toml"
    path.write_text(PAPER.replace(old, new, 1))
    with pytest.raises(InputError) as e:
        load_scenario(path)
    msg = str(e.value)
    assert msg.startswith(f"{path}: ")
    assert expected in msg
    assert "\n" not in msg


def test_unobservable_pair_names_the_direction(tmp_path: Path) -> None:
    path = tmp_path / "blind.toml"
    path.write_text(
        'name = "blind"\n[system]\nA = [[-1.0, 0.0], [0.0, -2.0]]\n'
        "[[agent]]\nC = [[1.0, 0.0]]\n[[agent]]\nC = [[2.0, 0.0]]\n"
        "[graph]\nadjacency = [[0, 1], [1, 0]]\n"
        "[observer]\nt_delta = 1.0\nomega = [1.0]\nomega_bar = 2.0\n"
        "[plant]\ndt = 0.001\nduration = 2.0\n"
    )
    with pytest.raises(
        InputError, match=r"not observable: no agent sees the direction x = \[0, 1\]"
    ):
        load_scenario(path)


def test_identical_outputs_warn_but_run(tmp_path: Path) -> None:
    text = PAPER.replace(
        "C = [[0.0, 0.0, 0.0, 2.0, 0.0, 0.0]]", "C = [[2.0, 0.0, 1.0, 0.0, 0.0, 1.0]]", 1
    )
    path = tmp_path / "twins.toml"
    path.write_text(
        text.replace(
            "C = [[1.0, 0.0, 2.0, 0.0, 0.0, 0.0],", "C = [[0.0, 0.0, 0.0, 2.0, 0.0, 0.0],", 1
        )
    )
    sc = load_scenario(path)
    assert sc.warnings and "agent[2].C and agent[3].C are identical" in sc.warnings[0]
    r = run_fdo("plan", str(path))
    assert "fdo: warning:" in r.stderr and "identical" in r.stderr


def test_cli_exit_code_and_one_line(tmp_path: Path) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(PAPER.replace("omega_bar = 2.0", "omega_barr = 2.0"))
    r = run_fdo("plan", str(path))
    assert r.returncode == 2
    assert (
        r.stderr
        == f"fdo: error: {path}: observer.omega_barr: unknown key (did you mean 'omega_bar'?)\n"
    )
    assert "Traceback" not in r.stderr
    r = run_fdo("--debug", "plan", str(path))
    assert r.returncode == 2 and "Traceback" in r.stderr


def test_missing_file_is_input_error(tmp_path: Path) -> None:
    r = run_fdo("plan", str(tmp_path / "nope.toml"))
    assert r.returncode == 2
    assert "cannot read the file" in r.stderr
