"""Delay and loss on every edge, bounded by ``tau_bar``, as pure functions of the message."""

# One path per module: this folder is the package fdo.netem (pyproject.toml's package-dir),
# never a top-level "netem" imported from a checkout's root as a second copy.
if __name__ != "fdo.netem":
    raise ImportError(f"import fdo.netem, not {__name__} (the folder is a part of the package fdo)")

from fdo.netem.model import EdgeModel, Hop, Netem, Transit, check_routes, due_sample
from fdo.netem.profiles import (
    Constant,
    DelayProfile,
    RandomWalk,
    Sine,
    Trace,
    Uniform,
    make_profile,
)

__all__ = [
    "Constant",
    "DelayProfile",
    "EdgeModel",
    "Hop",
    "Netem",
    "RandomWalk",
    "Sine",
    "Trace",
    "Transit",
    "Uniform",
    "check_routes",
    "due_sample",
    "make_profile",
]
