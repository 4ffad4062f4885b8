"""The node entry point: a parsed command line in, the node's exit code out.

The typer commands (cli/nodes.py) and the zygote's forked children (net/zygote.py) both end
here, so a node runs the same code whichever way it was started.
"""

from __future__ import annotations

import sys

from fdo.errors import InputError, RunError
from fdo.net.nodeargs import NodeArgs


def run(args: NodeArgs) -> int:
    """Run the node ``args`` describes (checked first); returns its exit code."""
    args.check()
    if args.role == "agent":
        from fdo.net.nodes import agent

        return agent.main(args)
    if args.role == "plant":
        from fdo.net.nodes import plant

        return plant.main(args)
    if args.role == "recorder":
        from fdo.net.nodes import recorder

        return recorder.main(args)
    from fdo.net.nodes import router

    return router.main(args)


def main(argv: list[str]) -> int:
    """``fdo <role> ...`` without the CLI: bad input is one line and exit 2, a failed run 1."""
    try:
        return run(NodeArgs.from_argv(argv))
    except InputError as e:
        print(f"fdo: error: {e}", file=sys.stderr)
        return 2
    except RunError as e:
        print(f"fdo: error: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("fdo: interrupted", file=sys.stderr)
        return 130
