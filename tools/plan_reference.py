"""Save, then compare, the plans of the examples and of small generated networks.

A change to the planner must leave every plan as it was. ``save DIR`` designs the plans of
``examples/*.toml`` and of generated networks (N = 20, 50, 100, seeds 0-2) under every
objective and writes one canonical JSON per plan to ``DIR``; ``check DIR`` designs them again
and names every plan that differs, exit status 1 if any does. The canonical form is taken
from the :class:`~fdo.topology.plan.Plan` object (``M`` in full, every channel's arrays, the
loads and trees), not from the plan file, so it does not depend on the file's format.

Run: ``.venv/bin/python -m tools.plan_reference save /tmp/plan-ref`` before the change,
``.venv/bin/python -m tools.plan_reference check /tmp/plan-ref`` after it.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from fdo.config.design import design
from fdo.config.generate import generate_scenario
from fdo.config.scenario import Scenario, load_scenario
from fdo.errors import InputError
from fdo.topology.cnsets import OBJECTIVES
from fdo.topology.plan import Plan

ROOT = Path(__file__).resolve().parent.parent
GENERATED = [(N, seed) for N in (20, 50, 100) for seed in (0, 1, 2)]


def canonical(plan: Plan) -> dict[str, Any]:
    """Everything a plan holds, as JSON data (arrays in full, floats exact)."""

    def arr(a: Any) -> Any:
        return None if a is None else np.asarray(a, dtype=np.float64).tolist()

    return {
        "n": plan.n,
        "objective": plan.objective,
        "fuse": plan.fuse,
        "adjacency": np.asarray(plan.adjacency).tolist(),
        "agents": [
            {
                "id": a.id,
                "n_i": a.n_i,
                "P": a.P,
                "cn": list(a.cn),
                "exact": a.exact,
                "rows": {str(j): list(r) for j, r in a.rows.items()},
                "routes": {str(j): list(r) for j, r in a.routes.items()},
                "own_rows": list(a.own_rows),
                "dropped_rows": list(a.dropped_rows),
                "channels": [
                    [c.row, arr(c.c), arr(c.a), arr(c.T_alpha), [list(x) for x in c.inputs]]
                    for c in a.channels
                ],
                "M": arr(a.M),
                "cond_M": a.cond_M,
                "weights": arr(a.weights),
                "weight_schedule": [[t, arr(W)] for t, W in a.weight_schedule],
            }
            for a in plan.agents
        ],
        "flows": [[f.origin, f.dest, list(f.rows), list(f.route)] for f in plan.flows],
        "edge_loads": [[u, v, x] for (u, v), x in plan.edge_loads().items()],
        "unicast": [[u, v, x] for (u, v), x in plan.unicast_edge_loads().items()],
        "trees": [
            [j, [[u, v, list(r)] for (u, v), r in t.rows.items()]] for j, t in plan.trees.items()
        ],
    }


def scenarios(tmp: Path) -> Iterator[tuple[str, Scenario]]:
    """``(name, scenario)`` for every example that loads and every generated network."""
    for path in sorted((ROOT / "examples").glob("*.toml")):
        try:
            yield path.stem, load_scenario(path)
        except InputError:
            continue  # an example that shows a refusal has no plan
    for N, seed in GENERATED:
        p = tmp / f"gen-N{N}-s{seed}.toml"
        p.write_text(generate_scenario(N, seed))
        yield p.stem, load_scenario(p)


def plans(tmp: Path) -> Iterator[tuple[str, dict[str, Any] | str]]:
    """``(name, canonical plan or the refusal's text)`` per scenario and objective."""
    for name, sc in scenarios(tmp):
        for obj in OBJECTIVES:
            try:
                yield f"{name}.{obj}", canonical(design(sc, obj))
            except InputError as e:
                yield f"{name}.{obj}", f"refused: {e}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("action", choices=("save", "check"))
    ap.add_argument("dir", type=Path)
    args = ap.parse_args(argv)
    args.dir.mkdir(parents=True, exist_ok=True)
    bad = 0
    with tempfile.TemporaryDirectory() as tmp:
        for name, got in plans(Path(tmp)):
            f = args.dir / f"{name}.json"
            if args.action == "save":
                f.write_text(json.dumps(got))
                continue
            if not f.exists():
                print(f"{name}: no saved reference")
                bad += 1
            elif json.loads(f.read_text()) != json.loads(json.dumps(got)):
                print(f"{name}: differs from the saved plan")
                bad += 1
    if args.action == "check":
        print("all plans identical" if not bad else f"{bad} plans differ")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
