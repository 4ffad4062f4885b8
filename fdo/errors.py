"""Errors meant for people: one line, naming the file and field, what was expected and found."""

from __future__ import annotations


class InputError(Exception):
    """Bad input (scenario, plan, command line). The CLI prints it as one line, exit code 2."""

    def __init__(self, message: str, *, source: str | None = None, field: str | None = None):
        self.source = source
        self.field = field
        where = ": ".join(p for p in (source, field) if p)
        super().__init__(f"{where}: {message}" if where else message)


class RunError(Exception):
    """A run failed for a reason other than bad input (a process died, a timeout). Exit 1."""


class Interrupted(RunError):
    """The user stopped a run (Ctrl-C). Exit 130, like a shell."""
