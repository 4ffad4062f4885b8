"""What a run means: metrics, the run directory (trace, metrics.json, figures), the comparison
of methods and its report. Engines come in as callables; nothing here imports the network."""
