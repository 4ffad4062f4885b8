"""One node command line (net/nodeargs.py): written by the launcher, read by every node.

``NodeArgs.to_argv`` is what the launcher spawns; a forked node reads it back with
``NodeArgs.from_argv`` and a fresh interpreter with the typer commands (cli/nodes.py): all
three must agree on every field, and bad input is one line naming the flag, exit 2.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest
from click.testing import CliRunner

from fdo.errors import InputError
from fdo.net.nodeargs import NodeArgs
from fdo.net.nodes import entry
from fdo.net.transport import ZenohOptions

ROOT = Path(__file__).resolve().parents[1]


def _cases(tmp_path: Path) -> list[NodeArgs]:
    conf = tmp_path / "z.json5"
    conf.write_text("{}\n")
    sc, plan, spec = tmp_path / "s.toml", tmp_path / "plan.json", tmp_path / "run.json"
    peer = ZenohOptions(listen=["tcp/127.0.0.1:7001"], connect=["tcp/127.0.0.1:7002"] * 2)
    return [
        NodeArgs("agent", sc, plan, "r1", "wall", "luenberger", id=3, spec=spec, zenoh=peer),
        NodeArgs("agent", sc, None, "default", id=1, metrics_port=9100),
        NodeArgs(
            "plant",
            sc,
            plan,
            "r2",
            expect_launcher=True,
            zenoh=ZenohOptions(mode="client", connect=["tcp/10.0.0.1:7447"], config_file=conf),
        ),
        NodeArgs("recorder", sc, plan, "r3", out=tmp_path / "out", figures=False),
        NodeArgs("recorder", sc, None, "r4", out=tmp_path / "o", expect_launcher=True, spec=spec),
        NodeArgs("router", zenoh=ZenohOptions(mode="router", listen=["tcp/0.0.0.0:7447"])),
    ]


def test_from_argv_reads_back_what_to_argv_writes(tmp_path: Path) -> None:
    for args in _cases(tmp_path):
        argv = args.to_argv()
        assert argv[0] == args.role
        assert NodeArgs.from_argv(argv) == args, argv


def test_the_typer_commands_parse_the_same_command_line(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A fresh interpreter (``python -m fdo <role> ...``) builds the very same NodeArgs."""
    import fdo.cli.app

    got: list[NodeArgs] = []

    def run(a: NodeArgs) -> int:
        got.append(a)
        return 0

    monkeypatch.setattr(entry, "run", run)
    runner = CliRunner()
    for args in _cases(tmp_path):
        res = runner.invoke(fdo.cli.app.command(), args.to_argv())
        assert res.exit_code == 0, (args.to_argv(), res.output)
        assert got.pop() == args


def test_flags_in_another_order_parse_the_same() -> None:
    a = NodeArgs.from_argv(["agent", "--id", "2", "s.toml", "-l", "tcp/h:1", "--run", "x"])
    assert (a.id, a.scenario, a.run, a.zenoh.listen) == (2, Path("s.toml"), "x", ["tcp/h:1"])


@pytest.mark.parametrize(
    ("argv", "field"),
    [
        (["agent", "s.toml"], "--id"),
        (["agent", "s.toml", "--id", "two"], "--id"),
        (["agent", "s.toml", "--id", "1", "--clock", "cpu"], "--clock"),
        (["recorder", "s.toml"], "--out"),
        (["plant", "s.toml", "--mode", "mesh"], "--mode"),
        (["plant", "s.toml", "--metrics-port", "70000"], "--metrics-port"),
        (["plant", "s.toml", "--run"], "--run"),
        (["plant", "s.toml", "--colour", "red"], "--colour"),
        (["plant"], "SCENARIO"),
        (["drone", "s.toml"], "role"),
    ],
)
def test_bad_input_names_the_flag(argv: list[str], field: str) -> None:
    with pytest.raises(InputError) as e:
        NodeArgs.from_argv(argv)
    assert e.value.field == field


def test_the_node_entry_point_says_bad_input_in_one_line(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert entry.main(["agent", "s.toml", "--clock", "cpu", "--id", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("fdo: error: --clock:"), err


def test_the_network_layer_imports_nothing_of_the_cli() -> None:
    """fdo.net sits below fdo.cli: the zygote and the nodes run without the command line."""
    bad = []
    for path in sorted((ROOT / "fdo" / "net").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            bad += [
                f"{path.name}: {n}" for n in names if n == "fdo.cli" or n.startswith("fdo.cli.")
            ]
    assert not bad, bad
