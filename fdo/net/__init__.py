"""The network shell: Zenoh transport (the only module that imports zenoh), node protocol,
the node processes, the launcher, network namespaces, compose files and wire-byte counters."""
