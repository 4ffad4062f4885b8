"""The ``fdo`` command line: one typer app (:mod:`fdo.cli.app`), one module per command."""
