"""The process commands: ``fdo plant``, ``fdo agent``, ``fdo recorder``, ``fdo router``.

Each is a thin wrapper around a typed ``main(config, zenoh_options)`` in net/nodes/, with the
same Zenoh flags for all of them.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Annotated

import typer

from fdo.errors import InputError
from fdo.net import security
from fdo.net.nodes.common import CLOCKS, NodeConfig
from fdo.net.protocol import ROUTER_PORT
from fdo.net.transport import MODES, ZenohOptions, make_config

Scenario = Annotated[Path, typer.Argument(help="Scenario file (TOML).")]
PlanFile = Annotated[
    Path | None,
    typer.Option(
        "--plan", help="The plan file (from fdo plan --out); default: design it from the scenario."
    ),
]
Run = Annotated[str, typer.Option("--run", help="Run id: the key-expression namespace.")]
Clock = Annotated[str, typer.Option("--clock", help="virtual (as fast as possible) or wall.")]
MethodOpt = Annotated[str, typer.Option("--method", help="Estimator of the agents.")]
Mode = Annotated[str, typer.Option("--mode", help="Zenoh mode: peer, client or router.")]
Listen = Annotated[
    list[str] | None, typer.Option("--listen", "-l", help="Endpoint to listen on (repeat).")
]
Connect = Annotated[
    list[str] | None, typer.Option("--connect", "-e", help="Endpoint to connect to (repeat).")
]
MetricsPort = Annotated[
    int | None,
    typer.Option("--metrics-port", help="Serve Prometheus metrics on this TCP port (/metrics)."),
]
ZConfig = Annotated[
    Path | None,
    typer.Option("--zenoh-config", help="A Zenoh JSON5 config file (flags apply on top)."),
]
TlsCa = Annotated[
    Path | None, typer.Option("--tls-ca", help="Mutual TLS: the run's CA certificate (PEM).")
]
TlsCert = Annotated[
    Path | None, typer.Option("--tls-cert", help="Mutual TLS: this process's certificate.")
]
TlsKey = Annotated[Path | None, typer.Option("--tls-key", help="Mutual TLS: its private key.")]
Acl = Annotated[
    Path | None,
    typer.Option("--acl", help="Access control: a JSON access_control section to enforce."),
]


def _zopts(
    mode: str,
    listen: list[str] | None,
    connect: list[str] | None,
    zconfig: Path | None,
    tls: tuple[Path | None, Path | None, Path | None, Path | None] = (None, None, None, None),
) -> ZenohOptions:
    if mode not in MODES:
        raise InputError(f"expected one of {', '.join(MODES)}, found {mode!r}", field="--mode")
    if zconfig is not None and not zconfig.is_file():
        raise InputError("no such file", field="--zenoh-config", source=str(zconfig))
    ca, cert, key, acl = tls
    flags = {"--tls-ca": ca, "--tls-cert": cert, "--tls-key": key, "--acl": acl}
    for flag, path in flags.items():
        if path is not None and not path.is_file():
            raise InputError("no such file", field=flag, source=str(path))
    given = [f for f in ("--tls-ca", "--tls-cert", "--tls-key") if flags[f] is not None]
    if given and len(given) < 3:
        missing = sorted({"--tls-ca", "--tls-cert", "--tls-key"} - set(given))
        raise InputError(
            f"mutual TLS needs all three; missing {', '.join(missing)}", field=given[0]
        )
    opts = ZenohOptions(
        mode=mode,
        listen=list(listen or []),
        connect=list(connect or []),
        config_file=zconfig,
        tls_ca=ca,
        tls_cert=cert,
        tls_key=key,
        acl_file=acl,
    )
    if ca is not None and cert is not None and key is not None:
        why = security.check_identity(security.Identity("", cert, key, ca))
        if why is not None:
            flag, msg = why.split(": ", 1)
            raise InputError(msg, field=flag)
    if acl is not None:
        try:
            make_config(opts)  # builds the configuration only; nothing is opened
        except ValueError as e:
            raise InputError(str(e), field="--acl", source=str(acl)) from None
    return opts


ExpectLauncher = Annotated[
    bool,
    typer.Option(
        "--expect-launcher",
        hidden=True,
        help="Started by fdo swarm up: wait for the launcher before starting/writing.",
    ),
]


def _cfg(
    scenario: Path,
    plan: Path | None,
    run: str,
    clock: str,
    method: str,
    expect_launcher: bool = False,
    metrics_port: int | None = None,
) -> NodeConfig:
    if metrics_port is not None and not 1 <= metrics_port <= 65535:
        raise InputError(f"expected a TCP port, found {metrics_port}", field="--metrics-port")
    if clock not in CLOCKS:
        raise InputError(f"expected one of {', '.join(CLOCKS)}, found {clock!r}", field="--clock")
    return NodeConfig(
        scenario=scenario,
        plan=plan,
        run=run,
        clock=clock,
        method=method,
        expect_launcher=expect_launcher,
        metrics_port=metrics_port,
    )


def agent_cmd(
    scenario: Scenario,
    id: Annotated[int, typer.Option("--id", help="Agent id (1..N).")],
    plan: PlanFile = None,
    run: Run = "default",
    clock: Clock = "virtual",
    method: MethodOpt = "kernel",
    mode: Mode = "peer",
    listen: Listen = None,
    connect: Connect = None,
    zenoh_config: ZConfig = None,
    tls_ca: TlsCa = None,
    tls_cert: TlsCert = None,
    tls_key: TlsKey = None,
    acl: Acl = None,
    metrics_port: MetricsPort = None,
) -> None:
    """One agent: its output key in, its reduced estimate out, relaying along CN routes."""
    from fdo.net.nodes import agent

    sys.exit(
        agent.main(
            _cfg(scenario, plan, run, clock, method, metrics_port=metrics_port),
            id,
            _zopts(mode, listen, connect, zenoh_config, (tls_ca, tls_cert, tls_key, acl)),
        )
    )


def plant_cmd(
    scenario: Scenario,
    plan: PlanFile = None,
    run: Run = "default",
    clock: Clock = "virtual",
    method: MethodOpt = "kernel",
    mode: Mode = "peer",
    listen: Listen = None,
    connect: Connect = None,
    zenoh_config: ZConfig = None,
    tls_ca: TlsCa = None,
    tls_cert: TlsCert = None,
    tls_key: TlsKey = None,
    acl: Acl = None,
    expect_launcher: ExpectLauncher = False,
    metrics_port: MetricsPort = None,
) -> None:
    """The plant: publishes every agent's output y_i(t_k), and the truth for the recorder."""
    from fdo.net.nodes import plant

    sys.exit(
        plant.main(
            _cfg(scenario, plan, run, clock, method, expect_launcher, metrics_port),
            _zopts(mode, listen, connect, zenoh_config, (tls_ca, tls_cert, tls_key, acl)),
        )
    )


def recorder_cmd(
    scenario: Scenario,
    out: Annotated[Path, typer.Option("--out", "-o", help="Run directory for the outputs.")],
    plan: PlanFile = None,
    run: Run = "default",
    clock: Clock = "virtual",
    method: MethodOpt = "kernel",
    mode: Mode = "peer",
    listen: Listen = None,
    connect: Connect = None,
    zenoh_config: ZConfig = None,
    tls_ca: TlsCa = None,
    tls_cert: TlsCert = None,
    tls_key: TlsKey = None,
    acl: Acl = None,
    figures: Annotated[bool, typer.Option(help="Write the PNG figures.")] = True,
    expect_launcher: ExpectLauncher = False,
    metrics_port: MetricsPort = None,
) -> None:
    """The recorder: collects truth, estimates and counters; writes the run directory."""
    from fdo.net.nodes import recorder

    sys.exit(
        recorder.main(
            _cfg(scenario, plan, run, clock, method, expect_launcher, metrics_port),
            out,
            _zopts(mode, listen, connect, zenoh_config, (tls_ca, tls_cert, tls_key, acl)),
            figures=figures,
        )
    )


def router_cmd(
    listen: Listen = None,
    mode: Mode = "router",
    connect: Connect = None,
    zenoh_config: ZConfig = None,
    tls_ca: TlsCa = None,
    tls_cert: TlsCert = None,
    tls_key: TlsKey = None,
    acl: Acl = None,
) -> None:
    """A Zenoh router in this process (no zenohd needed): routes between clients and peers."""
    import signal

    from fdo.net.transport import Transport

    opts = _zopts(
        mode,
        listen or [f"tcp/0.0.0.0:{ROUTER_PORT}"],
        connect,
        zenoh_config,
        (tls_ca, tls_cert, tls_key, acl),
    )
    stop = {"now": False}

    def on_signal(signum: int, frame: object) -> None:
        stop["now"] = True

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    with Transport(opts):
        print(f"[router] listening on {', '.join(opts.listen)}", file=sys.stderr, flush=True)
        while not stop["now"]:
            time.sleep(0.1)
