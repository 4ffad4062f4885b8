"""fdo: fixed-time convergent distributed observers of linear systems, on a real network.

In a notebook::

    import fdo
    run = fdo.simulate("examples/paper.toml")
    run.metrics.agent(1).accuracy.max_error_after_fixed_time
    run.plot_errors()

The packages (each also a top-level folder of the source tree; docs/architecture.md):

- :mod:`fdo.topology` the offline design: observability, Algorithm 1, rows ``T*``, trees;
- :mod:`fdo.agent` the estimator cores (kernel observer, baselines);
- :mod:`fdo.plant`, :mod:`fdo.netem` the plant and the network's delays and losses;
- :mod:`fdo.engine` the one delivery engine, :mod:`fdo.study` metrics and reports;
- :mod:`fdo.config` scenarios, :mod:`fdo.net` the processes on Zenoh, :mod:`fdo.cli` the CLI.
"""

from typing import TYPE_CHECKING as _TYPE_CHECKING
from typing import Any as _Any

from fdo import compiled as _compiled
from fdo.errors import InputError, RunError

# Before any other module of the package: the per-sample modules come from a compiled build
# when there is one made from these very sources (fdo.compiled; pure Python otherwise).
_compiled.use()

if _TYPE_CHECKING:
    from fdo.api import Run, design, load_scenario, simulate, swarm

#: The names the notebook API (:mod:`fdo.api`) lends this package, imported on first use.
_API = ("Run", "design", "load_scenario", "simulate", "swarm")

__all__ = ["InputError", "Run", "RunError", "design", "load_scenario", "simulate", "swarm"]


def __getattr__(name: str) -> _Any:
    # The API pulls in numpy, scipy and the engine: a node process (python -m fdo) that
    # never uses it should not pay for it at start-up.
    if name in _API:
        from fdo import api

        return getattr(api, name)
    raise AttributeError(f"module 'fdo' has no attribute {name!r}")


def __dir__() -> list[str]:
    # What a notebook's completion and dir(fdo) offer: the public names, not the imports.
    return sorted(__all__)
