"""``fdo compose`` and the shipped docker-compose.yml, without an engine.

The files are checked against the Compose specification's JSON schema and by Compose v1
itself (``docker-compose config``, when installed); every service command is parsed by fdo's
own command line, every mounted path resolved, and the healthchecks run for real against a
real router. tests/test_docker.py runs them on an engine.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
import yaml

from fdo.config.scenario import load_scenario
from fdo.net.compose import READY_FILE, compose_dict, listening_check
from fdo.net.launcher import free_ports
from fdo.net.nodes import common
from tests.helpers import EXAMPLES, ROOT, example, parse_fdo, run_fdo

try:  # recent typer vendors its own click; older ones use the click package
    from typer._click.exceptions import UsageError
except ImportError:  # pragma: no cover
    from click.exceptions import UsageError  # type: ignore[assignment]

COMPOSE = ROOT / "docker-compose.yml"
CHECK_JSONSCHEMA = Path(sys.executable).parent / "check-jsonschema"


def _schema_check(path: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [str(CHECK_JSONSCHEMA), "--builtin-schema", "vendor.compose-spec", str(path)],
        capture_output=True,
        text=True,
        timeout=60,
    )


def _interpolate(s: str) -> str:
    """What compose does with ``${VAR:-default}`` when VAR is unset."""
    out = re.sub(r"\$\{(\w+):-([^}]*)\}", lambda m: m.group(2), s)
    assert "$" not in out, f"an interpolation compose would not resolve to a default: {s}"
    return out


def _load(path: Path) -> dict[str, Any]:
    d = yaml.safe_load(path.read_text())
    assert isinstance(d, dict)
    return d


def test_top_level_compose_file_is_fdo_compose_of_the_paper_example() -> None:
    r = run_fdo("compose", "examples/paper.toml", cwd=ROOT)
    assert r.returncode == 0, r.stderr
    assert r.stdout == COMPOSE.read_text(), (
        "docker-compose.yml is stale: regenerate it with "
        "`fdo compose examples/paper.toml --out docker-compose.yml`"
    )


def test_compose_file_validates_against_the_compose_spec(tmp_path: Path) -> None:
    r = _schema_check(COMPOSE)
    assert r.returncode == 0, r.stdout + r.stderr
    # The check does reject what compose would: a misspelt dependency condition.
    bad = tmp_path / "bad.yml"
    bad.write_text(COMPOSE.read_text().replace("service_healthy", "healthy"))
    r = _schema_check(bad)
    assert r.returncode != 0 and "healthy" in r.stdout + r.stderr


@pytest.mark.skipif(shutil.which("docker-compose") is None, reason="no docker-compose (v1)")
def test_compose_v1_accepts_the_file(tmp_path: Path) -> None:
    # Compose v1 (1.29) refuses a top-level `name:`; `config` needs no engine.
    r = subprocess.run(
        ["docker-compose", "-f", str(COMPOSE), "config", "-q"],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=ROOT,
    )
    assert r.returncode == 0, r.stderr
    bad = tmp_path / "named.yml"
    bad.write_text("name: fdo-x\n" + COMPOSE.read_text().replace("./examples", str(EXAMPLES)))
    r = subprocess.run(
        ["docker-compose", "-f", str(bad), "config", "-q"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode != 0 and "name" in r.stderr


def test_no_service_is_a_one_shot_job() -> None:
    # Every service but the router ends only when the run does (after the recorder's stop):
    # nothing whose exit could stop the stack early, and no plan file to make first.
    d = _load(COMPOSE)
    assert "name" not in d
    assert sorted(d["services"]) == sorted(
        ["router", "plant", "recorder", *(f"agent-{i}" for i in range(1, 5))]
    )
    for svc in d["services"].values():
        assert "--plan" not in svc["command"]
        assert set(svc.get("depends_on", {})) <= {"router"}


def test_the_emitted_yaml_is_the_intended_mapping() -> None:
    sc = load_scenario(example("paper"))
    assert _load(COMPOSE) == compose_dict(sc, ROOT)


def test_every_service_command_is_a_valid_fdo_invocation() -> None:
    d = _load(COMPOSE)
    services = d["services"]
    roles = set()
    for name, svc in services.items():
        args = [_interpolate(a) for a in svc["command"]]
        ctx = parse_fdo(args)  # raises UsageError on anything fdo would refuse
        roles.add(args[0])
        if args[0] in ("agent", "plant", "recorder"):
            assert ctx.params["mode"] == "client"
            assert list(ctx.params["connect"]) == ["tcp/router:7447"]
            assert svc["depends_on"] == {"router": {"condition": "service_healthy"}}
            assert ctx.params["plan"] is None  # each node designs the plan itself
            assert ctx.params["metrics_port"] == 9464
        if args[0] == "agent":
            assert name == f"agent-{ctx.params['id']}"
        if args[0] == "router":
            assert list(ctx.params["listen"]) == ["tcp/0.0.0.0:7447"]
    assert roles == {"router", "agent", "plant", "recorder"}
    agents = sorted(n for n in services if n.startswith("agent-"))
    assert agents == [f"agent-{i}" for i in range(1, 5)]
    # The checker can fail: an option fdo does not have is a usage error.
    good = [_interpolate(a) for a in services["agent-1"]["command"]]
    with pytest.raises(UsageError, match="--bogus"):
        parse_fdo([*good, "--bogus"])


def test_every_mounted_path_exists_and_the_scenario_is_read_only() -> None:
    d = _load(COMPOSE)
    for svc in d["services"].values():
        mounts = {}
        for v in svc.get("volumes", []):
            src, dst, *mode = v.split(":")
            mounts[dst] = (src, mode)
        scen = [a for a in svc["command"] if a.startswith("/scenario/")]
        for a in scen:
            src, mode = mounts["/scenario"]
            assert mode == ["ro"]
            assert (ROOT / src / a.removeprefix("/scenario/")).is_file()
            load_scenario(ROOT / src / a.removeprefix("/scenario/"))
        if svc["command"][0] != "router":
            assert mounts["/run/fdo"][0] in d["volumes"]  # the named run volume


def test_a_generated_8_agent_scenario(tmp_path: Path) -> None:
    from fdo.config.generate import generate_scenario

    scen = tmp_path / "gen8.toml"
    scen.write_text(generate_scenario(8, seed=3))
    out = tmp_path / "deploy" / "compose.yml"
    out.parent.mkdir()
    r = run_fdo("compose", str(scen), "--out", str(out))
    assert r.returncode == 0, r.stderr
    assert r.stdout == ""
    r = _schema_check(out)
    assert r.returncode == 0, r.stdout + r.stderr
    services = _load(out)["services"]
    assert sorted(services) == sorted(
        ["router", "plant", "recorder", *(f"agent-{i}" for i in range(1, 9))]
    )
    for i in range(1, 9):
        args = [_interpolate(a) for a in services[f"agent-{i}"]["command"]]
        assert parse_fdo(args).params["id"] == i
    # Host paths are relative to the compose file's directory.
    assert services["agent-1"]["volumes"][0] == "..:/scenario:ro"


def test_compose_refuses_a_bad_scenario(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text(example("paper").read_text().replace("tau_bar = 0.27", "tau_bar = -1"))
    r = run_fdo("compose", str(bad))
    assert r.returncode == 2
    assert r.stdout == ""
    assert "tau_bar" in r.stderr and r.stderr.strip().count("\n") == 0


def test_compose_refuses_a_fault_schedule_naming_it() -> None:
    """Nobody would carry it out in containers: one line naming the field, exit 2."""
    for args in ([], ["--stack"], ["--run", "--out", "unused"]):
        r = run_fdo("compose", str(example("paper-kill")), *args)
        assert r.returncode == 2, r.stderr
        assert r.stdout == ""
        line = r.stderr.strip()
        assert line.count("\n") == 0 and "paper-kill.toml: fault[1]: " in line, line
        assert "fdo swarm up" in line


@pytest.mark.slow
def test_router_healthcheck_passes_only_while_a_router_listens() -> None:
    d = _load(COMPOSE)
    assert d["services"]["router"]["healthcheck"]["test"] == [
        "CMD",
        "python",
        "-c",
        listening_check(7447),
    ]
    (port,) = free_ports(1)

    def check() -> int:
        return subprocess.run([sys.executable, "-c", listening_check(port)]).returncode

    assert check() == 1
    exe = Path(sys.executable).parent / "fdo"
    router = subprocess.Popen(
        [str(exe), "router", "--listen", f"tcp/0.0.0.0:{port}"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        t_end = time.time() + 30
        while check() != 0:
            assert router.poll() is None, "the router died"
            assert time.time() < t_end, "the router never passed its healthcheck"
            time.sleep(0.2)
    finally:
        router.terminate()
        router.wait(timeout=10)
    assert check() == 1


class _FakeTransport:
    def __init__(self) -> None:
        self.tokens: list[str] = []

    def token(self, key: str) -> None:
        self.tokens.append(key)


def test_node_healthcheck_marker(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    marker = tmp_path / "ready"
    tr = _FakeTransport()
    monkeypatch.delenv(common.READY_ENV, raising=False)
    common.declare_alive(tr, "fdo/@v1/r/alive/agent/1")  # type: ignore[arg-type]
    assert tr.tokens == ["fdo/@v1/r/alive/agent/1"] and not marker.exists()
    monkeypatch.setenv(common.READY_ENV, str(marker))
    common.declare_alive(tr, "fdo/@v1/r/alive/agent/2")  # type: ignore[arg-type]
    assert marker.exists()
    svc = _load(COMPOSE)["services"]["agent-1"]
    assert svc["environment"][common.READY_ENV] == READY_FILE
    assert svc["healthcheck"]["test"] == ["CMD", "test", "-e", READY_FILE]
    assert os.path.isabs(READY_FILE)


def test_run_hands_the_host_blas_choice_to_every_node(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A host that forces an OpenBLAS kernel gets the same kernel in its containers (the
    thread count stays the image's); a host that forces none adds nothing."""
    from fdo.net.compose import stack_dict
    from fdo.net.dockerrun import host_blas_env

    sc = load_scenario(example("paper"))
    for k in [k for k in os.environ if k.startswith("OPENBLAS_")]:
        monkeypatch.delenv(k)
    assert host_blas_env() == {}
    monkeypatch.setenv("OPENBLAS_CORETYPE", "Haswell")
    monkeypatch.setenv("OPENBLAS_L2_SIZE", "262144")
    monkeypatch.setenv("OPENBLAS_NUM_THREADS", "4")
    blas = host_blas_env()
    assert blas == {"OPENBLAS_CORETYPE": "Haswell", "OPENBLAS_L2_SIZE": "262144"}
    for d in (compose_dict(sc, tmp_path, blas), stack_dict(sc, tmp_path, blas)):
        nodes = {k: v for k, v in d["services"].items() if k != "router"}
        assert len(nodes) == sc.system.N + 2
        for svc in nodes.values():
            assert svc["environment"]["OPENBLAS_CORETYPE"] == "Haswell"
            assert svc["environment"]["OPENBLAS_L2_SIZE"] == "262144"
            assert "OPENBLAS_NUM_THREADS" not in svc["environment"]


def test_stack_file(tmp_path: Path) -> None:
    out = tmp_path / "stack.yml"
    r = run_fdo("compose", str(example("ring-multihop")), "--stack", "--out", str(out))
    assert r.returncode == 0, r.stderr
    r = _schema_check(out)
    assert r.returncode == 0, r.stdout + r.stderr
    d = _load(out)
    assert d["networks"]["fdo"] == {"driver": "overlay", "attachable": True}
    # The scenario is a swarm config: no host path on any node of the swarm.
    cfg = d["configs"]["scenario"]
    src = (tmp_path / cfg["file"]).resolve()
    assert src == example("ring-multihop").resolve()
    assert cfg["name"] == f"fdo-scenario-{load_scenario(src).hash[:12]}"
    for name, svc in d["services"].items():
        assert svc["networks"] == ["fdo"]
        assert "volumes" not in svc and "build" not in svc
        assert svc["deploy"]["endpoint_mode"] == "dnsrr"  # no IPVS virtual IP
        args = [_interpolate(a) for a in svc["command"]]
        ctx = parse_fdo(args)
        if name == "router":
            assert svc["deploy"]["restart_policy"]["condition"] == "on-failure"
            continue
        # A finished node must not be restarted; the recorder runs where it can be copied.
        assert svc["deploy"]["restart_policy"]["condition"] == "none"
        assert svc["configs"] == [{"source": "scenario", "target": str(ctx.params["scenario"])}]
        assert list(ctx.params["connect"]) == ["tcp/router:7447"]
    assert d["services"]["recorder"]["deploy"]["placement"] == {
        "constraints": ["node.role == manager"]
    }


def test_run_without_an_engine_is_one_line_and_exit_2(tmp_path: Path) -> None:
    env = dict(os.environ, DOCKER_HOST="unix:///nonexistent/docker.sock")
    exe = Path(sys.executable).parent / "fdo"
    args = [str(exe), "compose", str(example("paper")), "--run", "--out", str(tmp_path / "r")]
    r = subprocess.run(args, capture_output=True, text=True, timeout=120, env=env)
    assert r.returncode == 2, r.stderr
    assert r.stderr.startswith("fdo: error: --run: no ") and r.stderr.count("\n") == 1
    assert not (tmp_path / "r").exists()
    # No docker command at all: the same, naming the package to install.
    env["PATH"] = str(tmp_path)
    r = subprocess.run(args, capture_output=True, text=True, timeout=120, env=env)
    assert r.returncode == 2
    assert r.stderr == "fdo: error: --run: no docker command (Debian: apt-get install docker.io)\n"
    r = run_fdo("compose", str(example("paper")), "--run")
    assert r.returncode == 2 and "--out" in r.stderr and r.stderr.count("\n") == 1
