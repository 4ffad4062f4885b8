"""Bandwidth against steady-state accuracy at reduced and event-triggered rates.

``python -m benchmarks.bench_rate [SCENARIO] [--duration S] [--quick]`` runs the kernel method
in process on the noisy case (default ``examples/paper-noisy.toml``, 20 s, steady-state RMS of
the worst agent over the last half, [10, 20] s) for ``send_every = 1, 2, 5, 10, 20, 50`` and
the event trigger at several thresholds (heartbeat 100 samples), and prints the markdown
table of ``fdo compare --rates`` with the verdict on the target: 10x fewer payload bytes
than ``m = 1`` at no more than 1.5x its RMS. ``--quick``: m = 1, 10, 50 and one threshold.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from fdo.config.scenario import load_scenario
from fdo.study.rates import rate_settings, rate_table, run_rates

ROOT = Path(__file__).resolve().parent.parent


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenario", nargs="?", default=str(ROOT / "examples" / "paper-noisy.toml"))
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--quick", action="store_true")
    a = ap.parse_args()
    sc = load_scenario(a.scenario)
    settings = rate_settings((1, 10, 50), ((0.01, True),)) if a.quick else rate_settings()
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        study = run_rates(
            sc,
            Path(tmp),
            duration=a.duration,
            settings=settings,
            progress=lambda s: print(
                f"  running {s} ({time.perf_counter() - t0:.0f} s)", flush=True
            ),
        )
    print()
    print(
        f"{sc.name}: {study.title}, {study.duration:g} s, worst agent's RMS over "
        f"[{study.window[0]:g}, {study.window[1]:g}] s ({time.perf_counter() - t0:.0f} s)"
    )
    print()
    print("\n".join(rate_table(study)))
    b, best = study.base, study.best()
    print()
    if best is None:
        print("target (10x fewer payload bytes at <= 1.5x the RMS of m = 1): not met")
    else:
        print(
            f"target met: {best.label}: {b.payload_bytes / best.payload_bytes:.1f}x fewer "
            f"payload bytes at {best.rms_worst / b.rms_worst:.2f}x the RMS of m = 1"
        )


if __name__ == "__main__":
    main()
