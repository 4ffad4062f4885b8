"""Eclipse Zenoh, and only here: sessions, publishers, subscribers, liveliness.

Choices that matter (see docs/network.md):

- data publishers are RELIABLE with BLOCK congestion control: Zenoh's default (DROP) loses
  messages silently under load, and a lost sample would stall a virtual-time run;
- multicast scouting is off and so is gossip: a peer talks to exactly the endpoints it is
  told to connect to, so when the launcher wires agents along the graph's edges the TCP
  links *are* the edges (peers do not broker for each other), and a message cannot travel
  between two agents that are not joined by an edge;
- callbacks run on Zenoh's threads and must not declare, undeclare, close or wait for a
  reply; a wall-clock agent handles its inputs in the callback and puts on its declared
  publishers from there (as zenoh-python's own ``z_pong`` example does), every other handler
  only puts the payload on the caller's queue;
- close undeclares everything first (an undrained subscriber can make close hang for 10 s).
"""

from __future__ import annotations

import contextlib
import json
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any

import zenoh

from fdo.net import security

MODES = ("peer", "client", "router")


@dataclass
class ZenohOptions:
    """How a process joins the network (the common ``--mode/--listen/--connect`` flags)."""

    mode: str = "peer"
    listen: list[str] = field(default_factory=list)
    connect: list[str] = field(default_factory=list)
    config_file: Path | None = None
    gossip: bool = False
    lease_ms: int = 2000
    # Mutual TLS (net/security.py): the run's CA, this process's certificate and key, and
    # the access-control section (a JSON file) every process of a secure run enforces.
    tls_ca: Path | None = None
    tls_cert: Path | None = None
    tls_key: Path | None = None
    acl_file: Path | None = None

    def to_args(self) -> list[str]:
        """The same options as command-line flags (for spawning a process)."""
        args = ["--mode", self.mode]
        for e in self.listen:
            args += ["--listen", e]
        for e in self.connect:
            args += ["--connect", e]
        if self.config_file is not None:
            args += ["--zenoh-config", str(self.config_file)]
        for flag, path in (
            ("--tls-ca", self.tls_ca),
            ("--tls-cert", self.tls_cert),
            ("--tls-key", self.tls_key),
            ("--acl", self.acl_file),
        ):
            if path is not None:
                args += [flag, str(path)]
        return args

    @property
    def secure(self) -> bool:
        """Whether this process speaks mutual TLS (a CA, a certificate and its key)."""
        return None not in (self.tls_ca, self.tls_cert, self.tls_key)


def make_config(opts: ZenohOptions) -> Any:
    """A ``zenoh.Config`` from a file (optional), with the explicit options applied on top."""
    if opts.mode not in MODES:
        raise ValueError(f"--mode: expected one of {', '.join(MODES)}, found {opts.mode!r}")
    conf = zenoh.Config.from_file(str(opts.config_file)) if opts.config_file else zenoh.Config()
    conf.insert_json5("mode", json.dumps(opts.mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", json.dumps(opts.gossip))
    conf.insert_json5("transport/link/tx/lease", json.dumps(opts.lease_ms))
    # Same-host Zenoh moves messages >= 3 KB through shared memory, around TCP: wire bytes
    # would then count a reference, not the data. Off, so a run measures what hosts would send.
    conf.insert_json5("transport/shared_memory/enabled", "false")
    if opts.secure:
        assert opts.tls_ca and opts.tls_cert and opts.tls_key
        ident = security.Identity("", opts.tls_cert, opts.tls_key, opts.tls_ca)
        for path, value in security.tls_config(ident).items():
            conf.insert_json5(path, json.dumps(value))
    if opts.acl_file is not None:
        try:
            conf.insert_json5("access_control", opts.acl_file.read_text())
        except zenoh.ZError as e:
            raise ValueError(f"not an access_control section: {_one_line(e)}") from None
    if opts.listen:
        conf.insert_json5("listen/endpoints", json.dumps(opts.listen))
    if opts.connect:
        conf.insert_json5("connect/endpoints", json.dumps(opts.connect))
        # Processes start in any order: keep trying (a client would otherwise give up at once).
        conf.insert_json5("connect/timeout_ms", "-1")
        conf.insert_json5("connect/exit_on_failure", "false")
        # ... and quickly: the default backoff (1 s, doubling to 4 s) delays a swarm's start.
        conf.insert_json5(
            "connect/retry", "{period_init_ms: 50, period_max_ms: 500, period_increase_factor: 1.5}"
        )
    return conf


def _one_line(e: Exception) -> str:
    """Zenoh's message without its source location and line breaks (a one-line error)."""
    msg = str(e).split(" at /", 1)[0].replace("\\n", " ")
    return " ".join(msg.split())


class Publisher:
    """A reliable, blocking publisher on one key."""

    def __init__(self, pub: Any, key: str) -> None:
        self._pub = pub
        self.key = key
        self.sent = 0
        self.bytes = 0

    def put(self, data: bytes) -> None:
        self._pub.put(data)
        self.sent += 1
        self.bytes += len(data)

    def matched(self) -> bool:
        """Whether at least one subscriber currently matches this key."""
        return bool(self._pub.matching_status.matching)


def wait_matched(pubs: list[Publisher], stop: Callable[[], bool], timeout: float = 30.0) -> None:
    """Block until every publisher has a subscriber (so nothing is published into the void).

    Raises TimeoutError naming the keys nobody listens to; returns early if ``stop()``.
    """
    t_end = time.time() + timeout
    while not all(p.matched() for p in pubs):
        if stop():
            return
        if time.time() > t_end:
            missing = [p.key for p in pubs if not p.matched()]
            raise TimeoutError(f"no subscriber on {', '.join(missing)} after {timeout:g} s")
        time.sleep(0.01)


Handler = Callable[[str, bytes], None]
LivelinessHandler = Callable[[str, bool], None]


class Transport:
    """One Zenoh session with what this process declared on it."""

    def __init__(self, opts: ZenohOptions) -> None:
        self.opts = opts
        self._session = zenoh.open(make_config(opts))
        self._declared: list[Any] = []
        self._lock = threading.Lock()
        self.closed = False

    def __enter__(self) -> Transport:
        return self

    def __exit__(
        self, et: type[BaseException] | None, ev: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def publisher(self, key: str, express: bool = True) -> Publisher:
        pub = self._session.declare_publisher(
            key,
            congestion_control=zenoh.CongestionControl.BLOCK,
            reliability=zenoh.Reliability.RELIABLE,
            priority=zenoh.Priority.DATA_HIGH,
            express=express,
        )
        self._declared.append(pub)
        return Publisher(pub, key)

    def subscribe(self, key: str, handler: Handler, network_thread: bool = False) -> None:
        """Call ``handler(key, payload)`` for every sample on ``key``.

        By default zenoh-python runs the handler on a Python thread of its own per subscriber,
        fed through a FIFO from the network thread. ``network_thread=True`` runs it on the
        Zenoh network thread that received the sample (zenoh-python's ``indirect=False``,
        marked unstable): one wake-up fewer per message; the handler must then be short and
        must not declare, undeclare, close or wait for a reply (putting on a declared
        publisher is what it may do).
        """

        def cb(sample: Any) -> None:
            handler(str(sample.key_expr), sample.payload.to_bytes())

        hd = zenoh.handlers.Callback(cb, indirect=False) if network_thread else cb
        self._declared.append(self._session.declare_subscriber(key, hd))

    def token(self, key: str) -> None:
        """Declare this process alive under ``key`` for as long as the session lives."""
        self._declared.append(self._session.liveliness().declare_token(key))

    def watch(self, key: str, handler: LivelinessHandler) -> None:
        """Call ``handler(key, alive)`` when a token matching ``key`` appears or goes."""

        def cb(sample: Any) -> None:
            handler(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)

        sub = self._session.liveliness().declare_subscriber(key, cb, history=True)
        self._declared.append(sub)

    def peers(self) -> list[str]:
        """Zenoh ids of the peers and routers this session has a transport to right now."""
        info = self._session.info
        return [str(z) for z in [*info.peers_zid(), *info.routers_zid()]]

    def close(self) -> None:
        with self._lock:
            if self.closed:
                return
            self.closed = True
        for d in reversed(self._declared):
            with contextlib.suppress(Exception):  # gone with a dead peer: nothing to release
                d.undeclare()
        self._declared.clear()
        self._session.close()  # type: ignore[no-untyped-call]
