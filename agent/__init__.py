"""Estimator cores: one kernel channel (kernel.py), the Theorem 2 agent (fixed_time.py),
the shared message and method types (core.py), the method registry (methods.py) and the
Luenberger-type baselines (baselines/).

Nothing is re-exported here on purpose: :mod:`fdo.agent.methods` imports the method modules
on demand so a node process pays only for the method it runs; import ``fdo.agent.<module>``.
"""

__all__: list[str] = []
