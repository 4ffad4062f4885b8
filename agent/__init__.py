"""Estimator cores: one kernel channel (kernel.py), the Theorem 2 agent (fixed_time.py),
the shared message and method types (core.py), the method registry (methods.py) and the
Luenberger-type baselines (baselines/).

Nothing is re-exported here on purpose: :mod:`fdo.agent.methods` imports the method modules
on demand so a node process pays only for the method it runs; import ``fdo.agent.<module>``.
"""

# One path per module: this folder is the package fdo.agent (pyproject.toml's package-dir),
# never a top-level "agent" imported from a checkout's root as a second copy.
if __name__ != "fdo.agent":
    raise ImportError(f"import fdo.agent, not {__name__} (the folder is a part of the package fdo)")

__all__: list[str] = []
