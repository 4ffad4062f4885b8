"""The container deployment, run for real on this machine's Docker engine.

The image is built offline exactly as docs/deploy.md says (a local base made with mmdebstrap
when there is none, the wheelhouse from this checkout, ``--network none``); then
``fdo compose SCENARIO --run`` and ``fdo compose SCENARIO --stack --run`` (a one-node swarm)
must give estimates bit-identical to ``fdo simulate``, and an agent's Prometheus endpoint is
scraped once. Without an engine every test here is skipped, with the reason.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import threading
import time
import urllib.request
from pathlib import Path
from typing import Any

import msgpack._cmsgpack as msgpack_so
import numpy as np
import pytest
from prometheus_client.parser import text_string_to_metric_families

from fdo.config.scenario import Scenario
from fdo.engine.inprocess import run_scenario
from fdo.net import dockerrun
from fdo.study.metrics import error_norms
from tests.helpers import ROOT, CpuSteal, real_time_or_xfail, run_fdo, short_file

# The first build (base, wheelhouse, image) takes minutes on a loaded machine.
pytestmark = [pytest.mark.docker, pytest.mark.slow, pytest.mark.timeout(1500)]

#: The local base (docs/deploy.md); FDO_DOCKER_BASE may name another.
BASE = "fdo-base:bookworm-slim"
MMDEBSTRAP = [
    "mmdebstrap",
    "--variant=minbase",
    "--include=python3,python3-venv,ca-certificates",
    *(f"--dpkgopt=path-exclude=/usr/share/{d}/*" for d in ("man", "doc", "locale", "info")),
    "--dpkgopt=path-include=/usr/share/doc/*/copyright",
    '--customize-hook=chroot "$1" sh -c \'apt-get install -y usr-is-merged'
    " && apt-get purge -y --auto-remove usrmerge perl perl-modules-5.36 libperl5.36'",
    "bookworm",
    "-",
]
IMAGE = "fdo:0.1.0"


def _docker(*args: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["docker", *args], capture_output=True, text=True, timeout=timeout)


def _engine_reason() -> str | None:
    """Why no engine can be used here (None: there is one)."""
    if shutil.which("docker") is None:
        return "no docker command (.ci/run installs docker.io)"
    try:
        r = _docker("info", "--format", "{{.ServerVersion}}", timeout=30)
    except subprocess.TimeoutExpired:
        return "docker info timed out"
    if r.returncode != 0:
        return f"no Docker engine answers: {r.stderr.strip().splitlines()[-1:]}"
    return None


@pytest.fixture(scope="module")
def image() -> str:
    """The image, built from this checkout offline (base and wheelhouse made when missing)."""
    reason = _engine_reason()
    if reason is not None:
        print(f"docker tests skipped: {reason}", file=sys.stderr)
        pytest.skip(reason)
    base = BASE
    if _docker("image", "inspect", base).returncode != 0:
        if shutil.which("mmdebstrap") is None:
            pytest.skip(f"no base image {base} and no mmdebstrap to make it")
        # As a context manager: the pipe is closed after (else a ResourceWarning, an error
        # under this suite's filterwarnings, on the first run of a fresh machine).
        with subprocess.Popen(MMDEBSTRAP, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL) as mk:
            imp = subprocess.run(
                ["docker", "import", "-", base], stdin=mk.stdout, capture_output=True, timeout=1200
            )
            made = mk.wait(timeout=60)
        assert made == 0 and imp.returncode == 0, imp.stderr
    wheels = ROOT / "wheels"
    r = subprocess.run(
        # The wheelhouse in the clone is the only cache (no pip cache outside it).
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "-q",
            "--no-cache-dir",
            "--find-links",
            str(wheels),
            ".",
            "setuptools>=77",
            "-w",
            str(wheels),
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert r.returncode == 0, r.stderr
    eng = dockerrun.find_engine(compose=False)
    t0 = time.time()
    dockerrun.ensure_image(
        eng, dockerrun.RunOptions(image=IMAGE, base=base, wheels=wheels, rebuild=True)
    )
    size = int(_docker("image", "inspect", "-f", "{{.Size}}", IMAGE).stdout)
    # A number to read, not a limit (docs/deploy.md has the measurements).
    print(f"image {IMAGE}: {size / 1e6:.0f} MB, built in {time.time() - t0:.0f} s", file=sys.stderr)
    return IMAGE


def test_a_stripped_wheel_is_a_valid_wheel(tmp_path: Path) -> None:
    """Shared objects smaller, everything else byte for byte, RECORD's hashes and sizes right."""
    import base64
    import hashlib
    import zipfile

    strip = shutil.which("strip")
    if strip is None:
        pytest.skip("no strip on this host (binutils)")
    so = Path(msgpack_so.__file__)
    src = tmp_path / "demo-1.0-py3-none-any.whl"
    files = {"demo/__init__.py": b"x = 1\n", f"demo/{so.name}": so.read_bytes()}
    with zipfile.ZipFile(src, "w") as z:
        for name, data in files.items():
            z.writestr(name, data)
        z.writestr("demo-1.0.dist-info/RECORD", "stale,sha256=nothing,1\n")
    dst = tmp_path / "out" / src.name
    dst.parent.mkdir()
    saved = dockerrun.strip_wheel(src, dst, strip)
    with zipfile.ZipFile(dst) as z:
        got = {i.filename: z.read(i) for i in z.infolist()}
    record = got.pop("demo-1.0.dist-info/RECORD")
    assert got["demo/__init__.py"] == files["demo/__init__.py"]
    assert 0 < len(got[f"demo/{so.name}"]) < len(files[f"demo/{so.name}"])
    assert saved == len(files[f"demo/{so.name}"]) - len(got[f"demo/{so.name}"])
    rows = {r.split(",")[0]: r.split(",")[1:] for r in record.decode().splitlines()}
    for name, data in got.items():
        h = base64.urlsafe_b64encode(hashlib.sha256(data).digest()).rstrip(b"=").decode()
        assert rows[name] == [f"sha256={h}", str(len(data))], name
    assert rows["demo-1.0.dist-info/RECORD"] == ["", ""] and len(rows) == len(got) + 1


def _short(tmp: Path, name: str, duration: float) -> Scenario:
    return short_file(tmp, name, duration)


def _bits(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a).view(np.uint64)


def _assert_same_as_simulate(sc: Scenario, out: Path) -> dict[str, Any]:
    ref = run_scenario(sc, "kernel")
    tr = np.load(out / "trace.npz")
    assert tr["xhat"].shape == ref.xhat.shape == (sc.system.N, sc.K, sc.system.n)
    assert np.array_equal(_bits(tr["xhat"]), _bits(ref.xhat))
    assert np.array_equal(tr["x"], ref.x)
    m: dict[str, Any] = json.loads((out / "metrics.json").read_text())
    assert m["engine"] == "swarm" and m["clock"] == "virtual"
    assert m["figures"].startswith("skipped: matplotlib is not installed")
    return m


class _Scraper(threading.Thread):
    """Scrape agent 1's /metrics once its run is over, and again until told to stop: the last
    scrape holds its final values (it lingers). Bundles due after the last sample still come
    in after it: one CI run scraped 901 of agent 1's 1001 in-bundles at ``samples == K``."""

    def __init__(self, prefix: str, K: int) -> None:
        super().__init__(daemon=True)
        self.prefix, self.K = prefix, K
        self.text: str | None = None
        self.stop = False

    def run(self) -> None:
        fmt = '{{.ID}} {{.Label "com.docker.compose.project"}}'
        while not self.stop:
            time.sleep(0.3)
            svc = "label=com.docker.compose.service=agent-1"
            ps = _docker("ps", "--filter", svc, "--format", fmt)
            ids = [ln.split()[0] for ln in ps.stdout.splitlines() if self.prefix in ln]
            if not ids:
                continue
            ip = _docker(
                "inspect", "-f", "{{range .NetworkSettings.Networks}}{{.IPAddress}}{{end}}", ids[0]
            ).stdout.strip()
            try:
                with urllib.request.urlopen(f"http://{ip}:9464/metrics", timeout=2) as resp:
                    text = resp.read().decode()
            except OSError:
                continue
            if f'fdo_samples_total{{node="1",role="agent"}} {float(self.K)}' in text:
                self.text = text


def _samples(text: str) -> dict[tuple[str, tuple[tuple[str, str], ...]], float]:
    out = {}
    for fam in text_string_to_metric_families(text):
        for s in fam.samples:
            out[(s.name, tuple(sorted(s.labels.items())))] = s.value
    return out


def test_compose_run_of_the_paper_example_is_bit_identical_and_serves_metrics(
    image: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    sc = _short(tmp_path, "paper", 2.0)
    out = tmp_path / "run"
    monkeypatch.setenv("FDO_METRICS_LINGER", "6")  # agent 1 serves its final values 6 s more
    scraper = _Scraper("fdo-paper-section-v-", sc.K)
    scraper.start()
    t0 = time.time()
    r = run_fdo("compose", str(sc.path), "--run", "--out", str(out), timeout=600)
    wall = time.time() - t0
    scraper.stop = True
    scraper.join(timeout=10)
    assert r.returncode == 0, r.stderr
    print(f"compose run (paper, {sc.K} samples): {wall:.1f} s", file=sys.stderr)
    m = _assert_same_as_simulate(sc, out)
    # Progress lines, then the teardown; nothing of the project is left.
    assert "recorder   exited 0" in r.stderr and "tearing down" in r.stderr
    assert (out / "logs" / "agent-1.log").read_text().count("done:") == 1
    left = _docker("ps", "-aq", "--filter", "label=com.docker.compose.project").stdout
    assert not [ln for ln in left.splitlines() if ln], "containers left behind"
    # The scrape: agent 1's counters equal what it reported in metrics.json.
    assert scraper.text is not None, "agent 1's metrics were never scraped"
    got = _samples(scraper.text)
    lab = (("node", "1"), ("role", "agent"))
    assert got[("fdo_samples_total", lab)] == sc.K
    into1 = [e for e in m["edges"] if e["dst"] == 1]
    assert into1
    for e in into1:
        key = tuple(sorted({**dict(lab), "src": str(e["src"]), "dst": "1"}.items()))
        if e["messages"]:
            assert got[("fdo_edge_messages_total", key)] == e["messages"]
            assert got[("fdo_edge_bytes_total", key)] == e["payload_bytes"]
    a1 = next(a for a in m["agents"] if a["id"] == 1)
    assert got.get(("fdo_late_messages_total", lab), 0.0) == a1["late_messages"]
    assert got.get(("fdo_stale_estimates_total", lab), 0.0) == a1["stale_estimates"]


def test_compose_run_of_a_multihop_example_is_bit_identical(image: str, tmp_path: Path) -> None:
    sc = _short(tmp_path, "ring-multihop", 2.0)
    out = tmp_path / "run"
    t0 = time.time()
    r = run_fdo("compose", str(sc.path), "--run", "--out", str(out), timeout=600)
    assert r.returncode == 0, r.stderr
    print(f"compose run (ring-multihop): {time.time() - t0:.1f} s", file=sys.stderr)
    m = _assert_same_as_simulate(sc, out)
    assert sum(a["relayed"] for a in m["agents"]) > 0  # multi-hop routes: relays did happen


class _Killer(threading.Thread):
    """``docker kill`` one service's container ``after`` seconds past the plant's start (its
    log line ``all N agents up``), in the first compose project named ``prefix...``."""

    def __init__(self, prefix: str, service: str, after: float) -> None:
        super().__init__(daemon=True)
        self.prefix, self.service, self.after = prefix, service, after
        self.killed = False
        self.stop = False

    def _id(self, service: str) -> str | None:
        fmt = '{{.ID}} {{.Label "com.docker.compose.project"}}'
        svc = f"label=com.docker.compose.service={service}"
        ps = _docker("ps", "--filter", svc, "--format", fmt).stdout.splitlines()
        return next((ln.split()[0] for ln in ps if self.prefix in ln), None)

    def run(self) -> None:
        while not self.stop:
            time.sleep(0.2)
            plant = self._id("plant")
            if plant is None or "agents up;" not in _docker("logs", plant).stderr:
                continue
            time.sleep(self.after)
            victim = self._id(self.service)
            if victim is not None:
                self.killed = _docker("kill", victim).returncode == 0
            return


def test_compose_wall_clock_run_goes_on_without_a_killed_agent_container(
    image: str, tmp_path: Path
) -> None:
    """``docker kill`` of agent 2's container mid-run (no schedule): the agents in the other
    containers see its token go and re-plan, the recorder completes without it, and the run
    exits 0 saying which agent was lost (before: the run ended there, exit 1)."""
    sc = short_file(tmp_path, "paper", 4.0, {"plant": {"dt": 0.005}})  # 200 Hz: 7 containers
    out = tmp_path / "run"
    killer = _Killer("fdo-paper-section-v-", "agent-2", 1.5)
    killer.start()
    with CpuSteal() as steal:
        cmd = ["compose", str(sc.path), "--run", "--clock", "wall", "--out", str(out)]
        r = run_fdo(*cmd, timeout=600)
    killer.stop = True
    assert killer.killed, r.stderr
    assert r.returncode == 0, r.stderr
    assert "agent-2 was lost during the run" in r.stderr, r.stderr
    m = json.loads((out / "metrics.json").read_text())
    assert m["clock"] == "wall"
    (f,) = m["faults"]
    assert (f["action"], f["target"], f["survivors"]) == ("died", "agent 2", [1, 3, 4]), f
    if f["replanned_at"] is None:
        # Only if the containers did not keep real time: in one CI run (1 kHz then) an agent
        # fell 2.9 s behind, and agent 3 stepped its last sample before agent 1 relayed it
        # the new plan's rows.
        real_time_or_xfail(m, steal)
    assert f["replanned_at"] is not None, f
    # From the rebuild on, every member's rows are in: a late block only makes a prediction.
    tr = np.load(out / "trace.npz")
    err = error_norms(tr["xhat"], tr["x"])
    after = err[[0, 2, 3], round(f["replanned_at"] / sc.system.dt) :]
    assert after.size and not np.isnan(after).any(), np.isnan(after).sum(axis=1)
    assert np.max(after) < m["convergence_threshold"], np.max(after, axis=1)


@pytest.fixture
def swarm(image: str) -> Any:
    """A one-node swarm (made here if the engine is in none; left again at the end)."""
    state = _docker("info", "--format", "{{.Swarm.LocalNodeState}}").stdout.strip()
    made = False
    if state != "active":
        r = _docker("swarm", "init", timeout=120)
        if r.returncode != 0:
            pytest.skip(f"docker swarm init failed: {r.stderr.strip()}")
        made = True
    yield
    if made:
        _docker("swarm", "leave", "--force", timeout=120)


def test_stack_run_on_a_one_node_swarm_is_bit_identical(swarm: Any, tmp_path: Path) -> None:
    sc = _short(tmp_path, "paper", 2.0)
    out = tmp_path / "run"
    t0 = time.time()
    r = run_fdo("compose", str(sc.path), "--stack", "--run", "--out", str(out), timeout=600)
    assert r.returncode == 0, r.stderr
    print(f"stack run (paper): {time.time() - t0:.1f} s", file=sys.stderr)
    _assert_same_as_simulate(sc, out)
    assert "removing stack" in r.stderr
    # The stack took its services, network and config with it.
    assert _docker("stack", "ls", "--format", "{{.Name}}").stdout.strip() == ""
    assert "-scenario" not in _docker("config", "ls", "--format", "{{.Name}}").stdout
