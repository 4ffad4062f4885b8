"""Offline design: per-agent observability, CN sets (Algorithm 1), rows ``T*``, routes, the plan."""

# One path per module: this folder is the package fdo.topology (pyproject.toml's package-dir),
# never a top-level "topology" imported from a checkout's root as a second copy.
if __name__ != "fdo.topology":
    raise ImportError(
        f"import fdo.topology, not {__name__} (the folder is a part of the package fdo)"
    )

from fdo.topology.cnsets import NoComplementarySet, choose_cn_sets
from fdo.topology.observability import (
    AgentObservability,
    Channel,
    agent_observability,
    canonical_channel,
    observable_basis,
    obsv,
    unobservable_direction,
)
from fdo.topology.plan import (
    AgentPlan,
    Flow,
    Plan,
    build_plan,
    plan_from_dict,
    plan_to_dict,
    read_plan,
    write_plan,
)

__all__ = [
    "AgentObservability",
    "AgentPlan",
    "Channel",
    "Flow",
    "NoComplementarySet",
    "Plan",
    "agent_observability",
    "build_plan",
    "canonical_channel",
    "choose_cn_sets",
    "observable_basis",
    "obsv",
    "plan_from_dict",
    "plan_to_dict",
    "read_plan",
    "unobservable_direction",
    "write_plan",
]
