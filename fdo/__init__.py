"""fdo: fixed-time convergent distributed observers of linear systems, on a real network.

The packages (each also a top-level folder of the source tree):

- :mod:`fdo.topology` the offline design: observability, Algorithm 1, rows ``T*``, routes;
- :mod:`fdo.agent` the estimator cores (kernel observer, baselines);
- :mod:`fdo.plant`, :mod:`fdo.netem` the plant and the network's delays and losses;
- :mod:`fdo.engine` the one delivery engine, :mod:`fdo.study` metrics and reports;
- :mod:`fdo.config` scenarios, :mod:`fdo.net` the processes on Zenoh, :mod:`fdo.cli` the CLI.
"""
