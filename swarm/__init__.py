"""fdo's shell: the CLI, scenarios, the in-process engine, the launcher and the process nodes."""
