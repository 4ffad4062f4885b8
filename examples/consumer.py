"""An independent consumer of a wall-clock swarm's estimates, written from docs/network.md.

Each agent ``i`` publishes its estimate of every sample on ``fdo/@v1/<run>/xhat/<i>`` as a
msgpack map ``{"v": 1, "m": "xhat", "i": i, "k": k, "t": t0 + k dt, "x": <n float64 LE>}``
(``t`` is the sample's wall time, on the host clock the plant keeps). This script needs
nothing of fdo: Zenoh, msgpack and numpy only. It subscribes to every agent's key, keeps the
newest estimate of each agent (what a controller would use) and measures the latency from the
plant's sample time to its receipt here.

Run it beside a swarm (``fdo swarm up SCENARIO --clock wall --run demo`` or nodes started by
hand), connected to any of its processes or its router::

    python examples/consumer.py --run demo --agents 4 --samples 5000 --connect tcp/127.0.0.1:7447

It prints one JSON line: per agent the samples received, the first and last sample index, how
many in between are missing, and the latency p50/p99/max in milliseconds.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import msgpack
import numpy as np
import zenoh


@dataclass
class Received:
    """What one agent's key has delivered so far."""

    samples: list[int] = field(default_factory=list)
    latency: list[float] = field(default_factory=list)  # receipt - sample time (s)
    newest: np.ndarray | None = None  # the newest estimate x_hat_i(t_k) ...
    newest_k: int = -1  # ... and its k
    bad: int = 0


def main(
    conf: zenoh.Config,
    run: str,
    agents: int,
    samples: int,
    timeout: float = 60.0,
) -> dict[str, Any]:
    """Receive every agent's per-sample estimate until sample ``samples - 1`` came from all.

    Parameters
    ----------
    conf
        How to join the swarm's network (a peer connected to one of its processes, say).
    run
        The run id (``fdo swarm up --run``).
    agents
        Agents ``1 .. agents`` to listen to.
    samples
        Samples in the run, ``K = duration / dt``: the last one ends the wait.
    timeout
        Give up this many seconds after the start, with what came so far.

    Returns
    -------
    dict
        Per agent (keys ``"1" ..``): ``received``, ``first``, ``last``, ``missing`` (samples
        between first and last that never came), ``in_order``, ``newest`` (the estimate of
        sample ``last``) and ``latency_ms`` (``p50``, ``p99``, ``max``).
    """
    got = {i: Received() for i in range(1, agents + 1)}
    lock = threading.Lock()
    finished = threading.Event()

    def on_sample(sample: zenoh.Sample) -> None:  # on a Zenoh thread: no Zenoh calls here
        t_rx = time.time()
        try:
            d = msgpack.unpackb(sample.payload.to_bytes(), raw=False)
            i, k, t = int(d["i"]), int(d["k"]), float(d["t"])
            x = np.frombuffer(d["x"], dtype="<f8")
        except (ValueError, KeyError, TypeError, msgpack.UnpackException):
            return
        with lock:
            r = got.get(i)
            if r is None or d.get("v") != 1 or d.get("m") != "xhat":
                return
            if k > r.newest_k:
                r.newest_k, r.newest = k, x
            r.samples.append(k)
            r.latency.append(t_rx - t)
            if all(g.newest_k >= samples - 1 for g in got.values()):
                finished.set()

    with zenoh.open(conf) as session:
        sub = session.declare_subscriber(f"fdo/@v1/{run}/xhat/*", on_sample)
        finished.wait(timeout)
        sub.undeclare()
    with lock:
        return {str(i): _summary(r) for i, r in got.items()}


def _summary(r: Received) -> dict[str, Any]:
    if not r.samples:
        return {"received": 0, "first": None, "last": None, "missing": None, "latency_ms": None}
    ks = np.array(r.samples)
    lat = np.array(r.latency) * 1e3
    first, last = int(ks.min()), int(ks.max())
    return {
        "received": len(ks),
        "first": first,
        "last": last,
        "missing": (last - first + 1) - len(np.unique(ks)),
        "in_order": bool(np.all(np.diff(ks) > 0)),
        "newest": None if r.newest is None else [float(v) for v in r.newest],
        "latency_ms": {
            "p50": float(np.percentile(lat, 50)),
            "p99": float(np.percentile(lat, 99)),
            "max": float(lat.max()),
        },
    }


def _config(connect: list[str], listen: list[str]) -> zenoh.Config:
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(connect))
        conf.insert_json5("connect/timeout_ms", "-1")
        conf.insert_json5("connect/exit_on_failure", "false")
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps(listen))
    return conf


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--run", required=True)
    ap.add_argument("--agents", type=int, required=True)
    ap.add_argument("--samples", type=int, required=True)
    ap.add_argument("--connect", action="append", default=[])
    ap.add_argument("--listen", action="append", default=[])
    ap.add_argument("--timeout", type=float, default=60.0)
    a = ap.parse_args()
    res = main(_config(a.connect, a.listen), a.run, a.agents, a.samples, a.timeout)
    print(json.dumps(res))
    sys.exit(0 if all(v["received"] for v in res.values()) else 1)
