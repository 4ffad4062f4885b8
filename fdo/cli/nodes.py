"""The process commands: ``fdo plant``, ``fdo agent``, ``fdo recorder``, ``fdo router``.

Each parses its flags into one :class:`~fdo.net.nodeargs.NodeArgs` (the launcher writes the
same with ``NodeArgs.to_argv``) and runs the node's entry point (net/nodes/entry.py).
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

import typer

from fdo.net.nodeargs import NodeArgs
from fdo.net.protocol import ROUTER_PORT
from fdo.net.transport import ZenohOptions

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
    ca, cert, key, acl = tls
    return ZenohOptions(
        mode=mode,
        listen=list(listen or []),
        connect=list(connect or []),
        config_file=zconfig,
        tls_ca=ca,
        tls_cert=cert,
        tls_key=key,
        acl_file=acl,
    )


ExpectLauncher = Annotated[
    bool,
    typer.Option(
        "--expect-launcher",
        hidden=True,
        help="Started by fdo swarm up: wait for the launcher before starting/writing.",
    ),
]


Spec = Annotated[
    Path | None,
    typer.Option("--spec", help="The run's decisions (run.json, written by fdo swarm up)."),
]


def _run(args: NodeArgs) -> None:
    from fdo.net.nodes import entry

    sys.exit(entry.run(args))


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
    spec: Spec = None,
) -> None:
    """One agent: its output key in, its reduced estimate out, relaying along CN routes."""
    _run(
        NodeArgs(
            "agent",
            scenario,
            plan,
            run,
            clock,
            method,
            id=id,
            spec=spec,
            metrics_port=metrics_port,
            zenoh=_zopts(mode, listen, connect, zenoh_config, (tls_ca, tls_cert, tls_key, acl)),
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
    spec: Spec = None,
) -> None:
    """The plant: publishes every agent's output y_i(t_k), and the truth for the recorder."""
    _run(
        NodeArgs(
            "plant",
            scenario,
            plan,
            run,
            clock,
            method,
            spec=spec,
            expect_launcher=expect_launcher,
            metrics_port=metrics_port,
            zenoh=_zopts(mode, listen, connect, zenoh_config, (tls_ca, tls_cert, tls_key, acl)),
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
    spec: Spec = None,
) -> None:
    """The recorder: collects truth, estimates and counters; writes the run directory."""
    _run(
        NodeArgs(
            "recorder",
            scenario,
            plan,
            run,
            clock,
            method,
            out=out,
            spec=spec,
            figures=figures,
            expect_launcher=expect_launcher,
            metrics_port=metrics_port,
            zenoh=_zopts(mode, listen, connect, zenoh_config, (tls_ca, tls_cert, tls_key, acl)),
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
    zopts = _zopts(
        mode,
        listen or [f"tcp/0.0.0.0:{ROUTER_PORT}"],
        connect,
        zenoh_config,
        (tls_ca, tls_cert, tls_key, acl),
    )
    _run(NodeArgs("router", zenoh=zopts))
