"""An agent process's Python work per output, without Zenoh.

Run: ``.venv/bin/python -m benchmarks.bench_agent_loop [--scenario examples/paper.toml]
[--duration 5] [--repeat 3]``.

Every agent's wall-clock loop (``net/nodes/agent.py`` ``_Loop``: decoding, the driver, the
runtime, the core, frames, estimate batches) runs in this one process, fed the plant's output
messages as the plant packs them and each other's link frames as they are put, through
in-memory publishers instead of Zenoh. Time is the sample's own (``t0 + k dt`` plus 0.5 ms),
so every step runs as soon as its inputs are in. What it prints is the CPU time per agent per
output, hot caches and no contention: the floor of what the wall-clock callback costs (the
processes of a real swarm pay it cold, about twice that, docs/benchmarks.md "Real time").
The estimates are checked against ``fdo simulate`` (exact to 1e-9 after the fixed time).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

import numpy as np

from fdo.config.design import design, method_for
from fdo.config.scenario import Scenario, load_scenario
from fdo.engine.clock import Clock
from fdo.engine.inprocess import run_scenario
from fdo.net.nodes.agent import Publishers, _Loop, driver_of, frames
from fdo.net.protocol import Keys, arr, pack, unarr, unpack
from fdo.topology.routes import out_neighbours

ROOT = Path(__file__).resolve().parent.parent


class _Pub:
    """A publisher that hands each put to a receiver at once (or keeps a count)."""

    def __init__(self, key: str, deliver: Any = None) -> None:
        self.key, self.deliver, self.sent, self.bytes = key, deliver, 0, 0

    def put(self, data: bytes) -> None:
        self.sent += 1
        self.bytes += len(data)
        if self.deliver is not None:
            self.deliver(self.key, data)

    def matched(self) -> bool:
        return False


def run(
    sc: Scenario, paced: bool = True, lagger: int = 0, burst: int = 1
) -> tuple[float, float, np.ndarray, dict[int, _Loop]]:
    """(CPU s of the agents' loops, CPU s of packing the outputs, estimates (N, K, n), the
    loops).

    ``lagger``: an agent that takes its outputs ``burst`` at a time, so that it falls behind
    real time and its frames reach the others late (what a starved process does);
    ``paced=False``: frames in handed over whole, as before :class:`~fdo.net.lookahead.Pacer`.
    """
    plan = design(sc)
    method = method_for(sc, plan, "kernel")
    keys = Keys("bench")
    loops: dict[int, _Loop] = {}
    now = [0.0]
    est: dict[int, list[np.ndarray]] = {i: [] for i in range(1, sc.system.N + 1)}

    def to(dst: int) -> Any:
        def deliver(key: str, data: bytes) -> None:
            loop = loops[dst]
            loop.handle("link", key, data)
            loop.tick(now[0])

        return deliver

    for i in range(1, sc.system.N + 1):
        drv, views = driver_of(sc, method, i, Clock.wall())  # as the agent process drives it
        pubs = {j: _Pub(keys.link(i, j), to(j)) for j in out_neighbours(plan.adjacency, i)}
        est_pub = _Pub("est", _keeper(est[i]))
        outs = Publishers(pubs, est_pub, _Pub("progress"), _Pub("stats"))  # type: ignore[arg-type]
        holder, pacer = frames(sc, plan.adjacency, i, Clock.wall())
        loops[i] = _Loop(
            i,
            drv,
            outs,
            time.time(),
            outputs=sc.system.C[i - 1].shape[0],
            holder=holder,
            pacer=pacer if paced else None,
            views=views,
        )
    plant, sensors = sc.plant(), sc.sensors()
    t0 = 1000.0
    c_pack = c_loop = 0.0
    backlog: list[bytes] = []
    for k in range(sc.K):
        c = time.process_time()
        msgs = [pack("y", k=k, y=arr(y), t0=t0) for y in sensors.sample(k, plant.step())]
        c_pack += time.process_time() - c
        now[0] = t0 + k * sc.system.dt + 5e-4
        c = time.process_time()
        for i, msg in enumerate(msgs, 1):
            if i == lagger:
                backlog.append(msg)
                if len(backlog) < burst and k < sc.K - 1:
                    continue
            for m in backlog if i == lagger else (msg,):
                loop = loops[i]
                loop.handle("y", keys.y(i), m)
                loop.tick(now[0])
            if i == lagger:
                backlog = []
        c_loop += time.process_time() - c
    xhat = np.full((sc.system.N, sc.K, sc.system.n), np.nan)
    for i, rows in est.items():
        if rows:
            xhat[i - 1, : len(rows)] = np.array(rows)
    return c_loop, c_pack, xhat, loops


def _keeper(out: list[np.ndarray]) -> Any:
    """The recorder's part: the estimates of each batch the loop sends, kept in order."""

    def keep(key: str, data: bytes) -> None:
        d = unpack(data, "est")
        assert d["k0"] == len(out), (d["k0"], len(out))
        out.extend(unarr(d["x"], (-1, d["n"])))

    return keep


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default=str(ROOT / "examples" / "paper.toml"))
    ap.add_argument("--duration", type=float, default=5.0)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    sc = load_scenario(Path(args.scenario)).with_duration(args.duration)
    ref = run_scenario(sc)
    k_fix = round(sc.fixed_time / sc.system.dt) + 1
    for r in range(args.repeat):
        c_loop, c_pack, xhat, _ = run(sc)
        err = float(np.nanmax(np.abs(xhat[:, k_fix:] - ref.xhat[:, k_fix:])))
        per = c_loop / (sc.system.N * sc.K) * 1e6
        print(
            f"run {r + 1}: {sc.name}, N = {sc.system.N}, {sc.K} samples: agents' loops "
            f"{c_loop:.2f} s "
            f"CPU = {per:.1f} us per agent per output; packing outputs {c_pack:.2f} s; "
            f"largest difference from fdo simulate after the fixed time {err:.1e}"
        )


if __name__ == "__main__":
    main()
