"""The one delivery engine: the agent runtime (relays, netem, due messages, counting), the
in-memory bus of the in-process run, the wire schema and the typed record of a run."""
