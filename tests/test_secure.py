"""Security: per-run certificates, mutual TLS on every link, access control per process.

Real processes and real Zenoh sessions throughout: an intruder (tests/secure_probe.py) holds
agent 3's genuine certificate and key and attacks an honest node, then a live swarm. Every
refusal is paired with a positive control (what the same session *may* do gets through), and
the witness test runs once without access control to show the attacks would otherwise land.
"""

from __future__ import annotations

import json
import stat
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import psutil
import pytest
from cryptography import x509
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import NameOID

from fdo.config.scenario import Scenario
from fdo.engine.inprocess import run_scenario
from fdo.net import security
from fdo.net.launcher import SwarmOptions, free_ports, swarm_up
from fdo.net.protocol import Keys
from tests.helpers import ROOT, example, run_fdo, short_file
from tests.test_netns import needs_netns

PAPER_ADJ = np.array([[0, 0, 1, 1], [1, 0, 1, 0], [0, 1, 0, 0], [1, 0, 0, 0]])


def _short(tmp: Path, duration: float) -> Scenario:
    return short_file(tmp, "paper", duration)


def _bits(a: np.ndarray) -> np.ndarray:
    return a.view(np.uint64)


def _probe(*args: str, stdin: int | None = None) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "tests.secure_probe", *args],
        cwd=ROOT,
        stdin=stdin,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _mode(p: Path) -> int:
    return stat.S_IMODE(p.stat().st_mode)


def test_pki_one_ca_per_run_one_certificate_per_process(tmp_path: Path) -> None:
    d = tmp_path / "secure"
    ids = security.make_pki(d, ["agent-1", "router"], {"router": ["10.0.0.7", "router"]}, "r")
    assert _mode(d) == 0o700
    assert sorted(p.name for p in d.iterdir()) == [
        "agent-1.key",
        "agent-1.pem",
        "ca.pem",
        "router.key",
        "router.pem",
    ]  # no CA key: nobody can issue another certificate for this run
    ca = x509.load_pem_x509_certificate((d / "ca.pem").read_bytes())
    ca_pub = ca.public_key()
    assert isinstance(ca_pub, ec.EllipticCurvePublicKey)
    for cn, ident in ids.items():
        assert _mode(ident.key) == 0o600
        cert = x509.load_pem_x509_certificate(ident.cert.read_bytes())
        assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == cn
        assert cert.issuer == ca.subject
        algo = cert.signature_hash_algorithm
        assert algo is not None
        ca_pub.verify(cert.signature, cert.tbs_certificate_bytes, ec.ECDSA(algo))  # or raises
        san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        hosts = {str(v) for v in san.get_values_for_type(x509.IPAddress)}
        hosts |= set(san.get_values_for_type(x509.DNSName))
        want = {"localhost", "127.0.0.1"} | ({"10.0.0.7", "router"} if cn == "router" else set())
        assert hosts == want


def test_rights_follow_the_graph() -> None:
    keys = Keys("r")
    r = security.rights(keys, PAPER_ADJ)
    b = keys.base
    # Agent 3 sends to agent 2 only, and is sent only its in-neighbours' (1 and 2) link keys.
    assert r["agent-3"].publish == (
        f"{b}/link/3/2",
        f"{b}/est/3",
        f"{b}/progress/3",
        f"{b}/stats/agent/3",
        f"{b}/view/3",
    )
    assert r["agent-3"].receive == (
        f"{b}/y/3",
        f"{b}/link/1/3",
        f"{b}/link/2/3",
        f"{b}/ctl",
        f"{b}/ack/agent/3",
        *(f"{b}/view/{j}" for j in (1, 2, 4)),
    )
    assert r["agent-3"].tokens == (f"{b}/alive/agent/3",)
    assert r["agent-3"].watch == (f"{b}/alive/recorder/*", f"{b}/alive/agent/*")
    # Acknowledgements come from the recorder alone, each to its own node.
    acking = [cn for cn, x in r.items() if cn != "router" and f"{b}/ack/*/*" in x.publish]
    assert acking == ["recorder"]
    assert r["plant"].receive[-1] == f"{b}/ack/plant/0"
    # Only the router (which forwards everyone's traffic) holds rights over every key.
    assert r["router"].receive == r["router"].publish == (f"{b}/**",)
    nodes = {cn: x for cn, x in r.items() if cn != "router"}
    assert [cn for cn, x in nodes.items() if keys.truth in x.receive] == ["recorder"]
    assert [cn for cn, x in nodes.items() if keys.truth in x.publish] == ["plant"]
    assert [cn for cn, x in nodes.items() if f"{b}/y/*" in x.publish] == ["plant"]
    acl = security.access_control(keys, PAPER_ADJ)
    assert acl["default_permission"] == "deny"
    assert {s["id"]: s["cert_common_names"] for s in acl["subjects"]}["agent-3"] == ["agent-3"]


@pytest.mark.parametrize("acl", [True, False], ids=["access-control", "control-experiment"])
def test_agent_certificate_cannot_act_for_others(tmp_path: Path, acl: bool) -> None:
    """Agent 3's certificate against an honest node: refused exactly where its role ends."""
    pki = tmp_path / "secure"
    security.make_pki(pki, ["plant", "agent-3"])
    keys = Keys("t")
    security.write_acl(pki / "acl.json", security.access_control(keys, PAPER_ADJ))
    ep = f"tls/127.0.0.1:{free_ports(1)[0]}"
    w = _probe(
        "witness", "--pki", str(pki), "--run", "t", "--listen", ep,
        *([] if acl else ["--no-acl"]), stdin=subprocess.PIPE,
    )  # fmt: skip
    try:
        assert w.stderr is not None and "listening" in w.stderr.readline()
        i = _probe(
            "intruder", "--pki", str(pki), "--run", "t", "--connect", ep,
            "--victim", "1:3", "1:4", "--allowed", "--timeout", "20",
        )  # fmt: skip
        out, err = i.communicate(timeout=60)
        assert i.returncode == 0, err
        rep: dict[str, Any] = json.loads(out)
        wout, werr = w.communicate("", timeout=30)
        assert w.returncode == 0, werr
    finally:
        for p in (w,):
            if p.poll() is None:
                p.kill()
    seen: dict[str, Any] = json.loads(wout)
    b = keys.base
    # No certificate, or no TLS: no session at all.
    assert rep["nocert"] == {ep: 0} and rep["plain"] == {ep: 0} and rep["live_while_refusing"]
    # With the certificate: connected, and the run's data flows to it where its role allows.
    assert rep["peers"] == 1 and rep["received"].get(f"{b}/y/3", 0) > 0
    # Positive controls: what agent 3 may publish and declare arrives.
    assert seen["puts"].get(f"{b}/link/3/2") == 1 and seen["puts"].get(f"{b}/est/3") == 1
    assert f"{b}/alive/agent/3" in seen["alive"]
    forged = {f"{b}/link/1/3", f"{b}/link/1/4", f"{b}/est/1"}
    if acl:
        assert not forged & set(seen["puts"]), seen  # agent 1's keys: refused
        assert f"{b}/alive/agent/2" not in seen["alive"]  # agent 2's token: refused
        assert rep["received"].get(f"{b}/truth", 0) == 0  # truth: not for agent 3
    else:  # the same attacks with no access control: every one lands
        assert forged <= set(seen["puts"]) and seen["puts"][f"{b}/link/1/3"] == 50
        assert f"{b}/alive/agent/2" in seen["alive"]
        assert rep["received"].get(f"{b}/truth", 0) > 0


def _listen_endpoints(launcher: psutil.Process, n: int, timeout: float = 60) -> list[str]:
    """Every node's ``--listen`` endpoint, read from its command line (what ps shows)."""
    t_end = time.time() + timeout
    while time.time() < t_end:
        eps = []
        for c in launcher.children(recursive=True):
            with_flag = c.cmdline()
            eps += [with_flag[k + 1] for k, a in enumerate(with_flag) if a == "--listen"]
        if len(eps) == n:
            return sorted(eps)
        time.sleep(0.05)
    raise AssertionError("the nodes did not start")


@pytest.mark.slow
def test_secure_swarm_refuses_an_intruder_and_stays_exact(tmp_path: Path) -> None:
    """A live secure run of the paper example under attack: bit-identical, exact, refused."""
    # Long enough to stay live while the intruder tries every endpoint three ways (its 12
    # refused sessions take about 7 s to open): with the virtual clock's lookahead frames an
    # 8 s run is over in about 3 s, and in about 1 s on a fast host.
    sc = _short(tmp_path, 60.0)
    out = tmp_path / "run"
    exe = Path(sys.executable).parent / "fdo"
    swarm = subprocess.Popen(
        [str(exe), "swarm", "up", str(sc.path), "--out", str(out), "--secure", "--run", "sec",
         "--no-live", "--no-figures"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        eps = _listen_endpoints(psutil.Process(swarm.pid), sc.system.N + 2)
        pki = out / "secure"
        keys_live = sorted(pki.glob("*.key"))
        assert len(keys_live) == sc.system.N + 3 and all(_mode(k) == 0o600 for k in keys_live)
        i = _probe(
            "intruder", "--pki", str(pki), "--run", "sec", "--connect", *eps,
            "--victim", "1:3", "1:4",
        )  # fmt: skip
        iout, ierr = i.communicate(timeout=90)
        assert i.returncode == 0, ierr
        _, err = swarm.communicate(timeout=180)
    finally:
        if swarm.poll() is None:
            swarm.kill()
    assert swarm.returncode == 0, err
    rep: dict[str, Any] = json.loads(iout)
    b = Keys("sec").base
    # Every endpoint is TLS, and none lets in a session without a certificate or without TLS.
    assert all(e.startswith("tls/127.0.0.1:") for e in eps)
    assert rep["nocert"] == dict.fromkeys(eps, 0) and rep["plain"] == dict.fromkeys(eps, 0)
    assert rep["live_while_refusing"], rep  # refused by nodes that were up, not by a run over
    print(f"\nrefusals tried in {rep['refusing_s']:.2f} s while the run was live")
    # Agent 3's certificate reached every node while the run was live, yet never the truth.
    assert rep["peers"] == len(eps) and rep["received"].get(f"{b}/y/3", 0) > 0
    assert rep["received"].get(f"{b}/truth", 0) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["secure"] is True
    assert sorted(e for p in m["processes"] for e in p["endpoints"]) == eps
    # Its forged rows on agent 1's links never reached agents 3 and 4: the run is the one
    # `fdo simulate` computes, bit for bit and message for message, and nobody dropped a
    # bad message (a forged row that got in would be counted either way).
    ref = run_scenario(sc, "kernel")
    tr = np.load(out / "trace.npz")
    assert np.array_equal(_bits(tr["xhat"]), _bits(ref.xhat))
    for e in m["edges"]:
        assert e["messages"] == ref.edges[(e["src"], e["dst"])].messages
    for a in m["agents"]:
        assert a["bad_messages"] == 0
        assert a["max_error_after_fixed_time"] <= 1e-6  # exact after the fixed time
    # The private keys went with the run; the certificates stay for the record.
    assert not list(pki.glob("*.key")) and len(list(pki.glob("*.pem"))) == sc.system.N + 4


@pytest.mark.slow
def test_secure_router_mode_is_bit_identical(tmp_path: Path) -> None:
    sc = _short(tmp_path, 1.5)
    m = swarm_up(
        sc, tmp_path / "run", SwarmOptions(router=True, secure=True, figures=False)
    ).to_dict()
    assert m["secure"] is True
    eps = {p["role"]: p["endpoints"] for p in m["processes"]}
    assert eps["router"][0].startswith("tls/127.0.0.1:")
    assert all(not v for r, v in eps.items() if r != "router")  # clients listen nowhere
    ref = run_scenario(sc, "kernel")
    tr = np.load(tmp_path / "run" / "trace.npz")
    assert np.array_equal(_bits(tr["xhat"]), _bits(ref.xhat))


@pytest.mark.slow
@pytest.mark.netns
@needs_netns
def test_secure_netns_mode_is_bit_identical(tmp_path: Path) -> None:
    """Separate network stacks: the router's certificate names its address on the bridge."""
    sc = _short(tmp_path, 1.5)
    out = tmp_path / "run"
    m = swarm_up(sc, out, SwarmOptions(netns=True, secure=True, figures=False)).to_dict()
    assert m["secure"] is True
    router = next(p for p in m["processes"] if p["role"] == "router")
    assert router["endpoints"] == ["tls/0.0.0.0:7447"]
    cert = x509.load_pem_x509_certificate((out / "secure" / "router.pem").read_bytes())
    san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert router["address"] in {str(v) for v in san.get_values_for_type(x509.IPAddress)}
    ref = run_scenario(sc, "kernel")
    tr = np.load(out / "trace.npz")
    assert np.array_equal(_bits(tr["xhat"]), _bits(ref.xhat))


_COMPOSE_PAIR = """
import json, sys, time
from pathlib import Path
from fdo.net.protocol import Keys
from fdo.net.transport import Transport, ZenohOptions
d, ep = Path(sys.argv[1]), sys.argv[2]
k = Keys("c")
got = []
rec = ZenohOptions(listen=[ep], config_file=d / "recorder.json")
ag = ZenohOptions(connect=[ep], config_file=d / "agent-1.json")
with Transport(rec) as r, Transport(ag) as a:
    for sub in (k.est("*"), k.truth):  # the recorder's own subscriptions
        r.subscribe(sub, lambda key, data: got.append(key))
    pubs = [a.publisher(key) for key in (k.est(1), k.truth, k.est(2))]
    t_end = time.time() + 20
    while not pubs[0].matched() and time.time() < t_end:
        time.sleep(0.02)
    for p in pubs:
        p.put(b"x")
    time.sleep(0.5)
    print(json.dumps({"peers": len(r.peers()), "got": got}))
"""


def test_service_configs_are_complete_zenoh_configs(tmp_path: Path) -> None:
    """What a compose generator gets: certificate files and a config file per service."""
    d = tmp_path / "deploy"
    names = ["agent-1", "recorder"]
    confs = security.service_configs(d, Keys("c"), PAPER_ADJ, {cn: [] for cn in names})
    assert sorted(confs) == names and _mode(d / "agent-1.key") == 0o600
    tls = confs["agent-1"]["transport"]["link"]["tls"]
    assert tls["connect_certificate"] == str(d / "agent-1.pem") and tls["enable_mtls"] is True
    assert confs["agent-1"]["access_control"]["default_permission"] == "deny"
    mounted = security.service_configs(
        tmp_path / "x", Keys("c"), PAPER_ADJ, {"plant": []}, cert_dir="/run/secure"
    )
    assert (
        mounted["plant"]["transport"]["link"]["tls"]["root_ca_certificate"] == "/run/secure/ca.pem"
    )
    for cn, conf in confs.items():
        (d / f"{cn}.json").write_text(json.dumps(conf))
    ep = f"tls/127.0.0.1:{free_ports(1)[0]}"
    r = subprocess.run(
        [sys.executable, "-c", _COMPOSE_PAIR, str(d), ep],
        capture_output=True, text=True, timeout=60, cwd=ROOT,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    rep = json.loads(r.stdout)
    # The two services meet over mutual TLS; agent 1's own estimate gets through, and
    # nothing that is not its own does.
    assert rep["peers"] == 1 and rep["got"] == [Keys("c").est(1)]


@pytest.fixture(scope="module")
def bad_inputs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A plan, certificates, an access-control file and a broken one (made once)."""
    root = tmp_path_factory.mktemp("bad")
    d = root / "secure"
    security.make_pki(d, ["plant", "agent-3"])
    security.write_acl(d / "acl.json", security.access_control(Keys("b"), PAPER_ADJ))
    (d / "broken.json").write_text('{"enabled": true, "rules": [{"id": "x"}]}')
    assert run_fdo("plan", str(example("paper")), "--out", str(root / "plan.json")).returncode == 0
    return root


def _tls(ca: str, cert: str, key: str) -> list[str]:
    return ["--tls-ca", f"{{d}}/{ca}", "--tls-cert", f"{{d}}/{cert}", "--tls-key", f"{{d}}/{key}"]


@pytest.mark.parametrize(
    ("flags", "field"),
    [
        (["--tls-ca", "{d}/ca.pem"], "--tls-ca"),  # one of three
        (_tls("ca.pem", "plant.pem", "agent-3.key"), "--tls-key"),  # not the cert's key
        (_tls("plant.pem", "plant.pem", "plant.key"), "--tls-cert"),  # not issued by that CA
        (["--acl", "{d}/broken.json"], "--acl"),
        (["--acl", "{d}/missing.json"], "--acl"),
    ],
)
def test_bad_security_flags_exit_2_naming_the_flag(
    bad_inputs: Path, flags: list[str], field: str
) -> None:
    d, plan = bad_inputs / "secure", bad_inputs / "plan.json"
    args = [f.format(d=d) for f in flags]
    r = run_fdo("agent", str(example("paper")), "--plan", str(plan), "--id", "1", *args, timeout=60)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("fdo: error:") and field in lines[0], lines
