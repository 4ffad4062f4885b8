"""Processes for tests/test_secure.py: an honest witness and an intruder, each a real session.

``python -m tests.secure_probe witness --pki DIR --run R --listen EP``
    An honest node: the plant's certificate and the run's access control (``--no-acl``:
    none, the control experiment showing what the rules stop). It publishes
    ``truth`` and ``y/3`` every 20 ms, subscribes to every link and estimate key, watches every
    liveliness token, and prints what reached it (JSON) when its stdin closes.

``python -m tests.secure_probe intruder --pki DIR --run R --connect EP ... --victim 1:3 ...``
    The attacker. For each endpoint, one session with no certificate (but trusting the run's
    CA, so only the *listener* can refuse it) and one over plain TCP. Then one session holding
    agent 3's certificate and key, connected to every endpoint: it subscribes to ``truth``
    and ``y/3``, declares agent 2's liveliness token, and, once ``y/3`` flows (the run is
    live), puts well-formed link messages on agent 1's link keys (``--victim 1:3``) and
    on keys only the plant may publish. ``--allowed`` also puts on keys agent 3 *may*
    publish and declares its own token (positive controls; never against a live swarm).
    Prints a JSON report.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from collections import Counter
from pathlib import Path

import numpy as np

from fdo.agent.core import KIND_Z
from fdo.engine.wire import Block, Bundle, encode
from fdo.net.protocol import Keys, arr, pack
from fdo.net.security import common_name
from fdo.net.transport import Transport, ZenohOptions


def _ident(
    pki: Path,
    cn: str,
    listen: list[str] | None = None,
    connect: list[str] | None = None,
    acl_file: Path | None = None,
) -> ZenohOptions:
    return ZenohOptions(
        listen=listen or [],
        connect=connect or [],
        tls_ca=pki / "ca.pem",
        tls_cert=pki / f"{cn}.pem",
        tls_key=pki / f"{cn}.key",
        acl_file=acl_file,
    )


def witness(a: argparse.Namespace) -> None:
    keys = Keys(a.run)
    got: Counter[str] = Counter()
    alive: set[str] = set()
    lock = threading.Lock()

    def on_put(key: str, data: bytes) -> None:
        with lock:
            got[key] += 1

    def on_alive(key: str, up: bool) -> None:
        with lock:
            if up:
                alive.add(key)

    acl = None if a.no_acl else a.pki / "acl.json"
    o = _ident(a.pki, "plant", listen=[a.listen], acl_file=acl)
    with Transport(o) as tr:
        tr.subscribe(keys.base + "/link/**", on_put)
        tr.subscribe(keys.est("*"), on_put)
        tr.watch(keys.base + "/alive/**", on_alive)
        truth, y3 = tr.publisher(keys.truth), tr.publisher(keys.y(3))
        print("listening", file=sys.stderr, flush=True)
        done = threading.Event()

        def wait_stdin() -> None:
            sys.stdin.read()
            done.set()

        threading.Thread(target=wait_stdin, daemon=True).start()
        k = 0
        while not done.wait(0.02):
            truth.put(pack("truth", k0=k, x=arr(np.zeros((1, 6))), n=6))
            y3.put(pack("y", k=k, y=arr(np.zeros(1)), t0=0.0))
            k += 1
    with lock:
        print(json.dumps({"puts": dict(got), "alive": sorted(alive)}))


def _ca_only(pki: Path) -> Path:
    """A Zenoh config that trusts the run's CA but has no certificate of its own."""
    p = pki / "ca-only.json"
    p.write_text(
        json.dumps({"transport": {"link": {"tls": {"root_ca_certificate": str(pki / "ca.pem")}}}})
    )
    return p


def intruder(a: argparse.Namespace) -> None:
    keys = Keys(a.run)
    ca_only = _ca_only(a.pki)
    got: Counter[str] = Counter()
    lock = threading.Lock()

    def on_put(key: str, data: bytes) -> None:
        with lock:
            got[key] += 1

    me = _ident(a.pki, common_name("agent", 3), connect=list(a.connect))
    puts = 0
    with Transport(me) as tr:
        for key in (keys.truth, keys.y(3), keys.status, keys.est("*")):
            tr.subscribe(key, on_put)
        tr.token(keys.alive("agent", 2))
        if a.allowed:
            tr.token(keys.alive("agent", 3))
        t_end = time.time() + a.timeout
        while got[keys.y(3)] == 0 and time.time() < t_end:  # wait for the run to be live
            time.sleep(0.01)
        time.sleep(0.5)  # truth, were it let through, would have come by now
        peers = len(tr.peers())
        with lock:
            received = dict(got)  # before the puts below, which its own subscribers would see
        # Sessions that must not get in, tried while the run is live (first, they could
        # outlast a short run on a fast host): TLS without a certificate, and plain TCP.
        t_refused = time.time()
        nocert = {
            e: Transport(ZenohOptions(connect=[e], listen=[], config_file=ca_only))
            for e in a.connect
        }
        plain = {
            e: Transport(ZenohOptions(connect=["tcp/" + e.split("/", 1)[1]], listen=[]))
            for e in a.connect
        }
        time.sleep(1.0)  # their handshakes, refused or not
        refused = {
            "nocert": {e: len(t.peers()) for e, t in nocert.items()},
            "plain": {e: len(t.peers()) for e, t in plain.items()},
        }
        with lock:  # outputs still came: the nodes were up while they refused
            live = got[keys.y(3)] > received.get(keys.y(3), 0)
        t_refused = time.time() - t_refused
        forged = []
        for v in a.victim:  # agent 1's link keys: a valid message from 1, wrong values
            src, dst = (int(x) for x in v.split(":"))
            for s in range(0, 2000, 40):
                b = Bundle(s, 0, (Block(KIND_Z, src, s, (0,), np.array([1e3])),))
                forged.append((keys.link(src, dst), encode(b)))
        forged += [
            (keys.truth, pack("truth", k0=0, x=arr(np.ones((1, 6))), n=6)),
            (keys.y(1), pack("y", k=0, y=arr(np.ones(2)), t0=0.0)),
            (keys.est(1), b"forged"),
        ]
        if a.allowed:  # agent 3 may publish these: they must arrive
            forged += [(keys.link(3, 2), b"allowed"), (keys.est(3), b"allowed")]
        pubs = {key: tr.publisher(key) for key in dict(forged)}
        for key, data in forged:
            pubs[key].put(data)
            puts += 1
        time.sleep(a.linger)
        report = {
            "peers": peers,
            "puts": puts,
            "received": received,
            **refused,
            "live_while_refusing": live,
            "refusing_s": t_refused,
        }
    for t in [*nocert.values(), *plain.values()]:
        t.close()
    print(json.dumps(report))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("role", choices=["witness", "intruder"])
    ap.add_argument("--pki", type=Path, required=True)
    ap.add_argument("--run", required=True)
    ap.add_argument("--listen", default="")
    ap.add_argument("--connect", nargs="*", default=[])
    ap.add_argument("--victim", nargs="*", default=[])
    ap.add_argument("--allowed", action="store_true")
    ap.add_argument("--no-acl", action="store_true")
    ap.add_argument("--timeout", type=float, default=30.0)
    ap.add_argument("--linger", type=float, default=1.5)
    a = ap.parse_args()
    (witness if a.role == "witness" else intruder)(a)


if __name__ == "__main__":
    main()
