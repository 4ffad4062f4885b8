"""Delay and loss on every edge, bounded by ``tau_bar``, as pure functions of the message."""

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
