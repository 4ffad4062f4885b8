"""The estimation methods fdo can run, by name (all share the engines and the network).

The method modules are imported on demand: a node process pays for the one it runs only
(scipy.signal, which the baselines' pole placement needs, costs a second to import).
"""

from __future__ import annotations

from fdo.agent.core import Method, SystemSpec
from fdo.topology import Plan

METHODS = ("kernel", "luenberger", "finite-time")


def make_method(name: str, spec: SystemSpec, plan: Plan) -> Method:
    """The method called ``name`` for this system and plan."""
    if name == "kernel":
        from fdo.agent.fixed_time import KernelMethod

        return KernelMethod(spec, plan)
    if name == "luenberger":
        from fdo.agent.baselines.luenberger import LuenbergerMethod

        return LuenbergerMethod(spec, plan)
    if name == "finite-time":
        from fdo.agent.baselines.finite_time import FiniteTimeMethod

        return FiniteTimeMethod(spec, plan)
    raise ValueError(f"expected one of {', '.join(METHODS)}, found {name!r}")
