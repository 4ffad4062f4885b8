"""Luenberger-type baselines that send all ``n`` states on every edge: Han et al.'s
consensus observer and a finite-time variant (docs/baselines.md)."""
