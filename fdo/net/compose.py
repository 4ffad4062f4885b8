"""``fdo compose``: a compose file (one host) or a stack file (a swarm) for one scenario.

One image for every service. Every node is a Zenoh *client* of the ``router`` service with
an explicit ``--connect tcp/router:7447``: multicast scouting does not cross container
networks (and is off anyway), and a client needs no address of its own that others must
reach. The node command lines are the launcher's (``NodeArgs.argv``), so a container
deployment and ``fdo swarm up --netns`` run exactly the same commands, except that no plan
file is given: every node designs the same plan from the scenario (``design`` is
deterministic), so there is no one-shot job whose exit could stop the stack (Compose v1's
``--exit-code-from`` aborts on the first container to exit).

The compose file is accepted by Compose v1 (docker-compose 1.29: no top-level ``name``) and
v2. The stack file (``docker stack deploy``) ships the scenario as a swarm config, so any
node of the swarm can run any service, on an attachable overlay network where the router is
reachable by its service name.

The YAML is written here rather than by a YAML library (PyYAML is not a runtime dependency):
only mappings, lists and strings occur, and every string that is not a plain token is quoted
as a JSON string, which is also a valid YAML double-quoted scalar.
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from fdo.config.scenario import Scenario
from fdo.net.nodeargs import NodeArgs
from fdo.net.prom import DEFAULT_PORT as METRICS_PORT
from fdo.net.prom import LINGER_ENV
from fdo.net.protocol import ROUTER_PORT
from fdo.net.wiring import served_wiring

IMAGE = "${FDO_IMAGE:-fdo:0.1.0}"
#: Where the scenario's directory is mounted (read-only) in every container.
SCENARIO_DIR = "/scenario"
#: The run volume: the plan file and the recorder's run directory.
RUN_DIR = "/run/fdo"
#: A node touches this once its liveliness token is declared (net.nodes.common).
READY_FILE = "/tmp/fdo-ready"
VOLUME = "fdo-run"


def listening_check(port: int) -> str:
    """Python code exiting 0 iff something listens on TCP ``port`` (IPv4) in this namespace.

    A listening socket is a /proc/net/tcp row with that local port, remote 0:0 and state 0A.
    Reading it opens no connection, so the router never sees a half-made session.
    """
    return (
        f"import sys; sys.exit(':{port:04X} 00000000:0000 0A' not in open('/proc/net/tcp').read())"
    )


def run_id_default(sc: Scenario) -> str:
    """A run id from the scenario file's name (a plain key chunk)."""
    return re.sub(r"[^A-Za-z0-9_-]+", "-", sc.path.stem).strip("-") or "run"


def _services(sc: Scenario) -> tuple[dict[str, list[str]], str]:
    """Every service's command (without the image's ``fdo`` entrypoint), and the run id."""
    scenario = Path(f"{SCENARIO_DIR}/{sc.path.name}")
    run = f"${{FDO_RUN:-{run_id_default(sc)}}}"
    na = NodeArgs(
        "agent",
        scenario,
        None,
        run,
        "${FDO_CLOCK:-virtual}",
        "${FDO_METHOD:-kernel}",
        metrics_port=METRICS_PORT,
    )
    w = served_wiring(sc.system.N, "router", ROUTER_PORT)
    assert w.router is not None
    # The image's entrypoint is ``fdo``: a service's command is the node's command line.
    cmds = {"router": NodeArgs("router", zenoh=w.router).to_argv()}
    for i, z in w.agents.items():
        cmds[f"agent-{i}"] = na.with_(id=i, zenoh=z).to_argv()
    cmds["plant"] = na.with_(role="plant", zenoh=w.plant).to_argv()
    out = Path(f"{RUN_DIR}/{run}")
    cmds["recorder"] = na.with_(role="recorder", out=out, zenoh=w.recorder).to_argv()
    return cmds, run


def _environment() -> dict[str, str]:
    return {"FDO_READY_FILE": READY_FILE, LINGER_ENV: f"${{{LINGER_ENV}:-0}}"}


def project_name(sc: Scenario) -> str:
    """A compose project / stack name from the scenario's name."""
    return re.sub(r"[^a-z0-9_-]+", "-", f"fdo-{sc.name}".lower()).strip("-")


def compose_dict(
    sc: Scenario, project_dir: Path, env: Mapping[str, str] | None = None
) -> dict[str, Any]:
    """The compose file as a mapping; paths on the host are relative to ``project_dir``.

    ``env`` is added to every node's environment (``fdo compose --run`` gives the host's
    BLAS choice: :func:`fdo.net.dockerrun.host_blas_env`).
    """
    src = Path(os.path.relpath(sc.path.resolve().parent, project_dir.resolve())).as_posix()
    src = src if src.startswith(".") else f"./{src}"
    volumes = [f"{src}:{SCENARIO_DIR}:ro", f"{VOLUME}:{RUN_DIR}"]
    cmds, _ = _services(sc)
    services: dict[str, Any] = {
        "router": {
            "image": IMAGE,
            "build": ".",
            "command": cmds.pop("router"),
            "healthcheck": {
                "test": ["CMD", "python", "-c", listening_check(ROUTER_PORT)],
                "interval": "1s",
                "timeout": "3s",
                "retries": 30,
            },
        },
    }
    for name, command in cmds.items():
        services[name] = {
            "image": IMAGE,
            "build": ".",
            "command": command,
            "environment": _environment() | dict(env or {}),
            "volumes": volumes,
            "depends_on": {"router": {"condition": "service_healthy"}},
            "healthcheck": {
                "test": ["CMD", "test", "-e", READY_FILE],
                "interval": "1s",
                "timeout": "3s",
                "retries": 120,
            },
        }
    return {"services": services, "volumes": {VOLUME: {}}}


def compose_yaml(sc: Scenario, project_dir: Path, env: Mapping[str, str] | None = None) -> str:
    """The compose file's text, with a header saying how it was made and how to run it."""
    rel = Path(os.path.relpath(sc.path.resolve(), project_dir.resolve())).as_posix()
    p = project_name(sc)
    head = (
        f"# Generated by `fdo compose {rel}`: {sc.name}, {sc.system.N} agents. Do not edit: "
        "regenerate.\n"
        f"# Run it all (build, up, wait, copy out, down): fdo compose {rel} --run --out DIR\n"
        f"# By hand (Compose v1 or v2; docs/deploy.md):  docker compose -p {p} up -d\n"
        f"#   docker wait $(docker compose -p {p} ps -q recorder)\n"
        f"#   docker cp $(docker compose -p {p} ps -q recorder):{RUN_DIR}/<run id> DIR\n"
        f"#   docker compose -p {p} down -v\n"
        "# Parameters: FDO_CLOCK (virtual|wall), FDO_RUN (run id), FDO_METHOD, FDO_IMAGE,\n"
        f"# {LINGER_ENV} (s to keep serving metrics on :{METRICS_PORT} after the run).\n"
    )
    return head + _emit(compose_dict(sc, project_dir, env), 0)


#: The stack's overlay network (attachable: a node outside the stack can join the run).
NETWORK = "fdo"


def stack_dict(
    sc: Scenario, project_dir: Path, env: Mapping[str, str] | None = None
) -> dict[str, Any]:
    """The stack file (``docker stack deploy``) as a mapping (``env`` as in :func:`compose_dict`).

    The scenario travels as a swarm config (no host path on any node); the run directory is
    the recorder container's own ``/run/fdo``, copied out with ``docker cp`` after the run;
    nothing restarts once it has finished, and the recorder runs on a manager.
    """
    rel = Path(os.path.relpath(sc.path.resolve(), project_dir.resolve())).as_posix()
    rel = rel if rel.startswith(".") else f"./{rel}"
    cmds, _ = _services(sc)
    config = [{"source": "scenario", "target": f"{SCENARIO_DIR}/{sc.path.name}"}]
    services: dict[str, Any] = {
        "router": {
            "image": IMAGE,
            "command": cmds.pop("router"),
            "networks": [NETWORK],
            # DNS gives the task's own address: no virtual IP, so no IPVS load balancer
            # (which a kernel may lack) between the nodes and their one router.
            "deploy": {"endpoint_mode": "dnsrr", "restart_policy": {"condition": "on-failure"}},
        }
    }
    for name, command in cmds.items():
        deploy: dict[str, Any] = {"endpoint_mode": "dnsrr", "restart_policy": {"condition": "none"}}
        if name == "recorder":
            deploy["placement"] = {"constraints": ["node.role == manager"]}
        services[name] = {
            "image": IMAGE,
            "command": command,
            "environment": _environment() | dict(env or {}),
            "configs": config,
            "networks": [NETWORK],
            "deploy": deploy,
        }
    return {
        "version": "3.8",
        "services": services,
        "networks": {NETWORK: {"driver": "overlay", "attachable": True}},
        # A config cannot change once made: its name carries the scenario's hash.
        "configs": {"scenario": {"name": f"fdo-scenario-{sc.hash[:12]}", "file": rel}},
    }


def stack_yaml(sc: Scenario, project_dir: Path) -> str:
    """The stack file's text, with a header saying how to deploy it."""
    rel = Path(os.path.relpath(sc.path.resolve(), project_dir.resolve())).as_posix()
    p = project_name(sc)
    head = (
        f"# Generated by `fdo compose {rel} --stack`: {sc.name}, {sc.system.N} agents. "
        "Regenerate.\n"
        "# Deploy on a swarm (from a manager; the image on every node):\n"
        f"#   docker stack deploy -c FILE {p}\n"
        f"# Or all of it (deploy, wait, copy out, rm): fdo compose {rel} --stack --run --out DIR\n"
        "# Parameters as for the compose file (docs/deploy.md).\n"
    )
    return head + _emit(stack_dict(sc, project_dir), 0)


# --- a small YAML emitter ----------------------------------------------------------------

_PLAIN = re.compile(r"(--)?[A-Za-z_/.][A-Za-z0-9_./-]*")
_RESERVED = {"y", "n", "yes", "no", "on", "off", "true", "false", "null"}
_FLOW = ("command", "test")
WIDTH = 100


def _scalar(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if v is None:
        raise TypeError(f"compose: unexpected value {v!r}")
    if isinstance(v, int):
        return str(v)
    s = str(v)
    if _PLAIN.fullmatch(s) and s.lower() not in _RESERVED:
        return s
    return json.dumps(s)


def _emit(d: dict[str, Any], indent: int) -> str:
    pad = " " * indent
    out = []
    for k, v in d.items():
        key = _scalar(k)
        if isinstance(v, dict):
            out.append(f"{pad}{key}:" + (" {}\n" if not v else "\n" + _emit(v, indent + 2)))
        elif isinstance(v, list) and k in _FLOW:
            out.append(_flow(f"{pad}{key}: ", [_scalar(x) for x in v], indent + 4))
        elif isinstance(v, list):
            out.append(f"{pad}{key}:\n" + "".join(_item(x, indent + 2) for x in v))
        else:
            out.append(f"{pad}{key}: {_scalar(v)}\n")
    return "".join(out)


def _item(x: Any, indent: int) -> str:
    """One block-list entry; a mapping's first key goes on the dash's line."""
    pad = " " * indent
    if not isinstance(x, dict):
        return f"{pad}- {_scalar(x)}\n"
    body = _emit(x, indent + 2)
    return f"{pad}- " + body[indent + 2 :]


def _flow(first: str, items: list[str], cont: int) -> str:
    """``key: [a, b, ...]``, wrapped at WIDTH, continuation lines indented under the key."""
    lines, cur = [], first + "["
    for n, it in enumerate(items):
        piece = it + ("]" if n == len(items) - 1 else ",")
        if len(cur) + 1 + len(piece) > WIDTH and not cur.endswith("["):
            lines.append(cur)
            cur = " " * cont + piece
        else:
            cur += ("" if cur.endswith("[") else " ") + piece
    lines.append(cur)
    return "\n".join(lines) + "\n"
