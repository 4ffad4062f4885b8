"""Luenberger-type baselines that send all ``n`` states on every edge: Han et al.'s
consensus observer and a finite-time variant (docs/baselines.md).

Nothing is re-exported here on purpose: the modules import scipy.signal (slow), and
:func:`fdo.agent.methods.make_method` imports them on demand only.
"""

__all__: list[str] = []
