"""Bad messages, counted by kind: what an agent dropped, and why.

Every message an agent receives either is what the plan says or is dropped and counted,
never raised: a malformed or hostile message must not stop an agent, nor grow its memory.
A count's name is ``channel.kind``: the channel the message came on (``link`` from another
agent, ``y`` from the plant, ``ctl`` from the launcher; ``core`` for what a core itself
refused), then one of :data:`KINDS`:

``oversized``       larger than :data:`MAX_BUNDLE_BYTES`, not even decoded
``malformed``       not msgpack, trailing bytes, or not a map
``version``         a map without the wire version (another protocol version, or none)
``schema``          a field missing or of the wrong type
``non_finite``      NaN or Inf among the values (or in a start time)
``shape``           well formed, but not the kind, rows or size this edge (or output) carries
``unknown_edge``    on a link this agent has no tree edge in from
``unknown_origin``  a block of an origin whose tree does not cross the link it came on
``duplicate``       a bundle (or output sample) this agent already has, or a block twice in one
``reordered``       older than the newest bundle on its link (Zenoh delivers a link in order)
``stale``           a block before its origin starts, or one the agent has already used
``future``          a sample more than :data:`HORIZON` ahead, or a block newer than its bundle
``rejected``        (``core.``) a message a core refused (a runtime check should catch it first)

A well-formed message forged with plausible content cannot be told from a real one (the real
one is then the duplicate): keeping strangers out is the job of Zenoh's TLS and ACLs
(docs/deploy.md); this is the job of making sure nothing they send crashes an agent.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # the runtime imports the wire, which imports this module
    from fdo.engine.runtime import AgentRuntime

__all__ = ["HORIZON", "KINDS", "MAX_BUNDLE_BYTES", "by_kind", "by_kind_of", "y_fault"]

#: Bundles above this size are dropped undecoded. A real one holds every block one edge
#: carries at one sample: at most a few hundred floats for the shipped examples.
MAX_BUNDLE_BYTES = 1 << 20
#: How far (samples) a sender may be ahead of an agent. Engines keep agents within the
#: plant's window (200 samples in virtual time, lock step in wall time); a bundle or an
#: output further ahead is junk, and accepting it would make every later, genuine one look old.
HORIZON = 4096

KINDS = (
    "oversized",
    "malformed",
    "version",
    "schema",
    "non_finite",
    "shape",
    "unknown_edge",
    "unknown_origin",
    "duplicate",
    "reordered",
    "stale",
    "future",
    "rejected",
)


def y_fault(rt: AgentRuntime, k: object, y: object, outputs: int) -> str | None:
    """Why output sample ``(k, y)`` is not one agent ``rt`` still needs, or None.

    Parameters
    ----------
    rt
        The receiving agent's runtime (its progress and the outputs it holds).
    k, y
        The sample index and the output vector ``y_i(t_k)`` as decoded.
    outputs
        ``m_i``, the length of ``y_i``.

    Returns
    -------
    One of :data:`KINDS`, or None for a sample to hand to :meth:`AgentRuntime.on_y`.
    """
    if type(k) is not int or k < 0 or not isinstance(y, np.ndarray):
        return "schema"
    if k <= rt.observed or k in rt.ys:
        return "duplicate"
    if k > max(rt.k, rt.observed) + HORIZON:
        return "future"
    if y.shape != (outputs,):
        return "shape"
    vals = y.tolist()  # a finite sum proves every value finite (engine/wire.py)
    if not math.isfinite(sum(vals)) and not all(map(math.isfinite, vals)):
        return "non_finite"
    return None


def by_kind(rt: AgentRuntime) -> dict[str, int]:
    """Every drop of agent ``rt`` by ``channel.kind``, sorted, with the core's refusals.

    ``sum(by_kind(rt).values())`` is the agent's ``bad_messages``.
    """
    return by_kind_of([rt], rt.core.stats.bad_messages)


def by_kind_of(rts: Sequence[AgentRuntime], core_rejected: int) -> dict[str, int]:
    """The drops of several runtimes of one agent (its fault epochs) by ``channel.kind``,
    sorted, with ``core_rejected`` messages its core refused."""
    c: Counter[str] = Counter()
    for rt in rts:
        c.update(rt.bad_kinds)
    if core_rejected:
        c["core.rejected"] += core_rejected
    return dict(sorted(c.items()))
