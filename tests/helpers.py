"""Helpers shared by the tests (fixtures live in conftest.py; tests import from here only).

Variants of the shipped examples are made by changing loaded values, never by editing the
file's text: a text ``.replace`` that no longer matches changes nothing and says nothing,
whereas a key that does not exist here fails loudly.
"""

from __future__ import annotations

import copy
import os
import subprocess
import sys
import time
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from fdo.config.scenario import Scenario, load_scenario
from fdo.config.tomlwrite import dumps
from fdo.engine.membership import EPOCH_GUARD
from fdo.engine.record import RunRecord
from fdo.study.metrics import CONVERGED

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = ROOT / "examples"


def example(name: str) -> Path:
    """The shipped example ``examples/<name>.toml``."""
    return EXAMPLES / f"{name}.toml"


def run_fdo(
    *args: str, timeout: float = 120, cwd: Path | None = None, wrap: list[str] | None = None
) -> subprocess.CompletedProcess[str]:
    """Run the real ``fdo`` console script (a fresh process), capturing its output.

    ``wrap``: a command that runs it (``setpriv ...``: with fewer privileges).
    """
    exe = Path(sys.executable).parent / "fdo"
    env = dict(os.environ, COLUMNS="200")
    return subprocess.run(
        [*(wrap or []), str(exe), *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=cwd,
        env=env,
    )


def parse_fdo(args: list[str]) -> Any:
    """Parse ``fdo ARGS`` the way the console script would, without running it.

    Returns the subcommand's click context; raises ``click.UsageError`` where fdo would refuse.
    """
    import typer
    from click import UsageError

    from fdo.cli.app import app

    root: Any = typer.main.get_command(app)
    ctx = root.make_context("fdo", list(args), resilient_parsing=False)
    sub = root.get_command(ctx, args[0])
    if sub is None:
        raise UsageError(f"no such command {args[0]!r}")
    return sub.make_context(args[0], list(args[1:]), parent=ctx, resilient_parsing=False)


def short(name: str, duration: float, **overrides: Any) -> Scenario:
    """Example ``name`` run for ``duration`` seconds, with fields of ``Scenario`` or of its
    ``system`` replaced.

    ``overrides`` go through ``dataclasses.replace`` (an unknown field is a TypeError).
    """
    import dataclasses

    from fdo.agent.core import SystemSpec

    sc = load_scenario(example(name)).with_duration(duration)
    own = {f.name for f in dataclasses.fields(SystemSpec)}
    system = {k: v for k, v in overrides.items() if k in own}
    rest = {k: v for k, v in overrides.items() if k not in own}
    if system:
        rest["system"] = dataclasses.replace(sc.system, **system)
    return dataclasses.replace(sc, **rest) if rest else sc


def _merge(doc: dict[str, Any], extra: dict[str, Any]) -> None:
    """``extra`` into ``doc``: tables merge key by key, arrays of tables are appended to."""
    for k, v in extra.items():
        if isinstance(v, dict) and isinstance(doc.get(k), dict):
            _merge(doc[k], v)
        elif isinstance(v, list) and isinstance(doc.get(k), list):
            doc[k] = doc[k] + copy.deepcopy(v)
        else:
            doc[k] = copy.deepcopy(v)


def variant_file(
    tmp: Path,
    name: str,
    duration: float | None = None,
    extra: dict[str, Any] | None = None,
) -> Path:
    """A variant of example ``name`` written as ``tmp/<name>.toml`` (for the processes).

    The example's TOML is loaded, ``plant.duration`` set and ``extra`` merged in (tables key by
    key, ``[[network.edge]]`` and other arrays of tables appended), then written back with
    ``fdo.config.tomlwrite.dumps``.
    """
    doc = tomllib.loads(example(name).read_text())
    if duration is not None:
        doc["plant"]["duration"] = float(duration)
    _merge(doc, extra or {})
    p = tmp / f"{name}.toml"
    p.write_text(dumps(doc))
    return p


def short_file(
    tmp: Path, name: str, duration: float, extra: dict[str, Any] | None = None
) -> Scenario:
    """:func:`variant_file`, loaded (so ``sc.path`` is a file the processes can read)."""
    sc = load_scenario(variant_file(tmp, name, duration, extra))
    assert sc.duration == duration, (sc.duration, duration)
    return sc


def with_baselines(tmp: Path, name: str, baselines: dict[str, dict[str, Any]]) -> Scenario:
    """Example ``name`` with ``[baselines.<section>]`` tables, loaded (and so validated)."""
    return load_scenario(variant_file(tmp, name, extra={"baselines": baselines}))


def edge(src: int, dst: int, **fields: Any) -> dict[str, Any]:
    """One ``[[network.edge]]`` override, for ``extra={"network": {"edge": [...]}}``."""
    return {"src": src, "dst": dst, **fields}


def cycle_loads(rows: dict[int, dict[int, tuple[int, ...]]], N: int) -> dict[tuple[int, int], int]:
    """Floats per sample on each edge ``a -> a+1`` of the directed ring ``1 -> 2 -> .. -> N -> 1``.

    ``rows[i][j]`` are the rows member ``j`` owes agent ``i`` (the plan's choice). On a directed
    cycle the route from ``j`` to ``i`` is forced, ``j, j+1, .., i``, so each edge's load follows
    from the rows alone, without the plan's routes or ``Plan.edge_loads``: the flow ``j -> i``
    crosses ``a -> a+1`` iff ``(a - j) mod N < (i - j) mod N``.
    """
    load = {(a, a % N + 1): 0 for a in range(1, N + 1)}
    for i, members in rows.items():
        for j, r in members.items():
            for a in range(1, N + 1):
                if (a - j) % N < (i - j) % N:
                    load[(a, a % N + 1)] += len(r)
    return load


def sample(run: RunRecord, t: float) -> int:
    """The index of the sample nearest ``t``."""
    return int(np.argmin(np.abs(run.t - t)))


def max_error(run: RunRecord, t: float) -> float:
    """``max_i |x_hat_i(t) - x(t)|_inf`` at the sample nearest ``t``."""
    return float(np.abs(run.xhat[:, sample(run, t)] - run.x[sample(run, t)]).max())


#: The delay of every edge of examples/paper.toml (s).
PAPER_DELAY = 0.27


def kill_at(tmp: Path, duration: float, *faults: tuple[float, str, str]) -> Scenario:
    """The paper example for ``duration`` seconds with ``[[fault]]`` ``(at, action, target)``."""
    extra: dict[str, Any] = {"fault": [{"at": at, "action": a, "target": t} for at, a, t in faults]}
    return short_file(tmp, "paper", duration, extra)


#: The wall-clock fault runs sample at 500 Hz: at 1 kHz the paper example's swarm needs about
#: the two cores of this host by itself (docs/benchmarks.md), agents fall behind real time
#: and the run measures the host; at 500 Hz it keeps up.
WALL_DT = 0.002


def wall_kill_at(tmp: Path, duration: float, *faults: tuple[float, str, str]) -> Scenario:
    """:func:`kill_at` at :data:`WALL_DT`."""
    extra: dict[str, Any] = {
        "fault": [{"at": at, "action": a, "target": t} for at, a, t in faults],
        "plant": {"dt": WALL_DT},
    }
    return short_file(tmp, "paper", duration, extra)


def rank(M: np.ndarray) -> int:
    """The numerical rank of ``M`` (tolerance relative to its largest entry)."""
    return int(np.linalg.matrix_rank(M, tol=1e-9 * max(1.0, float(np.abs(M).max()))))


def threshold(run: RunRecord) -> float:
    """The error below which an estimate of ``run`` counts as converged."""
    return CONVERGED * float(np.max(np.linalg.norm(run.x, axis=1)))


def pids_of(name: str, pids: set[int]) -> Any:
    """A swarm ``on_status`` callback that adds the pids of the processes named ``name``."""

    def watch(sw: Any) -> None:
        pids.update(p.popen.pid for p in sw.procs if p.name == name and p.popen)

    return watch


class CpuSteal:
    """CPU time the hypervisor took from this VM while a block ran (Linux ``/proc/stat``).

    A wall-clock run needs the CPU time it was sized for: on this 2-core VM six processes at
    1 kHz use most of both cores, so when the host steals a large share (seen at 50 %), no
    code keeps real time and a real-time assertion would measure the host, not fdo.

    ``stolen``: seconds stolen over every CPU (the ``steal`` counter, the eighth field of the
    ``cpu`` line, in clock ticks); ``elapsed``: wall seconds of the block; ``share``: stolen
    over the CPU time the block's elapsed time held (``elapsed`` times the CPUs). All three
    stay ``None`` where the counter cannot be read.
    """

    def __init__(self) -> None:
        self.stolen: float | None = None
        self.elapsed: float | None = None
        self.share: float | None = None
        self._start: tuple[float, float] | None = None

    @staticmethod
    def _read() -> float | None:
        """Seconds stolen so far, over every CPU (``None``: no counter here)."""
        try:
            f = Path("/proc/stat").read_text().split("\n")[0].split()
        except OSError:
            return None
        if len(f) < 9 or f[0] != "cpu":
            return None
        return int(f[8]) / os.sysconf("SC_CLK_TCK")

    def __enter__(self) -> CpuSteal:
        steal = self._read()
        self._start = None if steal is None else (steal, time.monotonic())
        return self

    def __exit__(self, *exc: object) -> None:
        steal, now = self._read(), time.monotonic()
        if self._start is None or steal is None:
            return
        self.stolen, self.elapsed = steal - self._start[0], now - self._start[1]
        if self.elapsed > 0:
            self.share = self.stolen / (self.elapsed * (os.cpu_count() or 1))


#: A wall-clock run whose agents fell this far behind real time did not run in real time.
BEHIND_MS = 200.0
#: A run behind real time is the host's doing (xfail) only if the host stole more than this
#: share of the CPU time the run's elapsed time held; below it, the slowdown is fdo's.
STEAL_XFAIL = 0.10


def real_time_or_xfail(m: dict[str, Any], steal: CpuSteal, frozen: int | None = None) -> None:
    """xfail when the host measurably took the run's CPU time: a survivor fell more than
    :data:`BEHIND_MS` behind the plant and the host stole more than :data:`STEAL_XFAIL` of the
    CPU time meanwhile (``frozen``: an agent whose steps were late by the schedule, stopped
    and continued, is not counted). A run behind real time without that much steal is left
    to the test's own bounds: a slowdown nobody stole is fdo's to answer for."""
    worst = max(
        a["latency_ms"]["max"] for a in m["agents"] if a.get("latency_ms") and a["id"] != frozen
    )
    if worst <= BEHIND_MS or steal.share is None or steal.share <= STEAL_XFAIL:
        return
    pytest.xfail(
        f"an agent fell {worst:.0f} ms behind real time while the host stole "
        f"{steal.stolen:.2f} s of CPU in {steal.elapsed:.1f} s ({steal.share:.0%} of "
        f"{os.cpu_count()} CPUs, over the {STEAL_XFAIL:.0%} allowed; load average "
        f"{os.getloadavg()[0]:.1f})"
    )


def split_view_or_xfail(
    views: dict[int, Any], starts: set[int], m: dict[str, Any], steal: CpuSteal
) -> None:
    """xfail a wall-clock run whose survivors started the new view at different samples only
    when that is the host's doing: an agent fell behind by more than the epoch guard (so the
    news reached it late) and the host stole more than :data:`STEAL_XFAIL` of the CPU."""
    if len(starts) <= 1:
        return
    worst = max(a["latency_ms"]["max"] for a in m["agents"] if a.get("latency_ms"))
    if worst > EPOCH_GUARD * 1e3 and steal.share is not None and steal.share > STEAL_XFAIL:
        pytest.xfail(
            f"views split {views}: an agent fell {worst:.0f} ms behind real time while the "
            f"host stole {steal.share:.0%} of the CPU"
        )


def random_system(
    rng: np.random.Generator, n: int, N: int, density: float
) -> tuple[np.ndarray, list[np.ndarray], np.ndarray]:
    """A random sparse ``(A, [C_i], adjacency)``: distinct stable modes, 1-2 sensor rows per
    agent of 1-2 states each, and each directed edge present with probability ``density``."""
    A = rng.normal(size=(n, n)) * (rng.random((n, n)) < 0.35)
    A[np.diag_indices(n)] = -1.0 - rng.permutation(n) * 0.7  # distinct modes, sparse coupling
    C = []
    for _ in range(N):
        m = int(rng.integers(1, 3))
        Ci = np.zeros((m, n))
        for r in range(m):
            cols = rng.choice(n, size=int(rng.integers(1, 3)), replace=False)
            Ci[r, cols] = rng.choice([-2.0, -1.0, 1.0, 2.0], size=cols.size)
        C.append(Ci)
    adj = (rng.random((N, N)) < density).astype(np.int64)
    np.fill_diagonal(adj, 0)
    return A, C, adj


def interruptible() -> None:
    """``preexec_fn`` for a launched ``fdo``: SIGINT back to its default action.

    A shell starts background jobs with SIGINT ignored and children inherit that, so a
    suite started in the background would test a launcher that cannot see Ctrl-C.
    """
    import signal

    signal.signal(signal.SIGINT, signal.SIG_DFL)
