"""net/transport.py without a session: the flags a spawned process gets and the Zenoh config."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from fdo.net.protocol import ROUTER_PORT
from fdo.net.transport import MODES, ZenohOptions, make_config
from tests.helpers import parse_fdo


def _get(conf: Any, key: str) -> Any:
    return json.loads(conf.get_json(key))


@pytest.mark.parametrize(
    "opts",
    [
        ZenohOptions(),
        ZenohOptions(mode="client", connect=[f"tcp/router:{ROUTER_PORT}"]),
        ZenohOptions(
            mode="peer",
            listen=["tcp/10.0.0.1:7000", "tcp/10.0.0.1:7001"],
            connect=["tcp/10.0.0.2:7000", "tcp/10.0.0.3:7000"],
        ),
    ],
    ids=["default", "client", "two-each"],
)
def test_to_args_round_trips_through_the_node_command_line(opts: ZenohOptions) -> None:
    """What the launcher passes on is what ``fdo agent`` parses back, option for option."""
    args = ["agent", "s.toml", "--plan", "p.json", "--id", "1", *opts.to_args()]
    ctx = parse_fdo(args)
    assert ctx.params["mode"] == opts.mode
    assert list(ctx.params["listen"] or []) == opts.listen
    assert list(ctx.params["connect"] or []) == opts.connect
    assert ctx.params["zenoh_config"] is None


def test_to_args_carries_the_config_file(tmp_path: Path) -> None:
    f = tmp_path / "z.json5"
    ctx = parse_fdo(["plant", "s.toml", "--plan", "p.json", *ZenohOptions(config_file=f).to_args()])
    assert Path(ctx.params["zenoh_config"]) == f


def test_make_config_sets_the_documented_keys() -> None:
    opts = ZenohOptions(
        mode="client", listen=["tcp/0.0.0.0:7000"], connect=["tcp/r:1"], lease_ms=1234
    )
    conf = make_config(opts)
    assert _get(conf, "mode") == "client"
    # A peer talks only to the endpoints it is given: no multicast, no gossip, no shm.
    assert _get(conf, "scouting/multicast/enabled") is False
    assert _get(conf, "scouting/gossip/enabled") is False
    assert _get(conf, "transport/shared_memory/enabled") is False
    assert _get(conf, "transport/link/tx/lease") == 1234
    assert _get(conf, "listen/endpoints") == ["tcp/0.0.0.0:7000"]
    assert _get(conf, "connect/endpoints") == ["tcp/r:1"]
    # Processes start in any order: retry forever, quickly.
    assert _get(conf, "connect/timeout_ms") == -1
    assert _get(conf, "connect/exit_on_failure") is False
    assert _get(conf, "connect/retry")["period_init_ms"] == 50


def test_make_config_without_connect_leaves_the_retry_defaults() -> None:
    conf = make_config(ZenohOptions(gossip=True))
    assert _get(conf, "mode") == "peer"
    assert _get(conf, "scouting/gossip/enabled") is True
    assert _get(conf, "connect/endpoints") == []


def test_make_config_reads_a_file_and_applies_the_flags_on_top(tmp_path: Path) -> None:
    f = tmp_path / "z.json5"
    f.write_text('{ mode: "router", metadata: { name: "from-file" } }')
    conf = make_config(ZenohOptions(mode="peer", config_file=f))
    assert _get(conf, "metadata") == {"name": "from-file"}
    assert _get(conf, "mode") == "peer"  # the flag wins over the file


def test_make_config_refuses_an_unknown_mode() -> None:
    assert MODES == ("peer", "client", "router")
    with pytest.raises(ValueError, match="--mode: expected one of peer, client, router"):
        make_config(ZenohOptions(mode="broker"))
