"""The estimation methods fdo can run, by name (all share the engines and the network)."""

from __future__ import annotations

from agent.core import Method, SystemSpec
from agent.fixed_time import KernelMethod
from topology import Plan

METHODS = ("kernel",)


def make_method(name: str, spec: SystemSpec, plan: Plan) -> Method:
    """The method called ``name`` for this system and plan."""
    if name == "kernel":
        return KernelMethod(spec, plan)
    raise ValueError(f"expected one of {', '.join(METHODS)}, found {name!r}")
