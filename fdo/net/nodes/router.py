"""The router process: a Zenoh router in this process (no zenohd needed)."""

from __future__ import annotations

import signal
import sys
import time

from fdo.net.nodeargs import NodeArgs
from fdo.net.transport import Transport


def main(args: NodeArgs) -> int:
    """Route between clients and peers until SIGINT or SIGTERM; returns the exit code."""
    stop = {"now": False}

    def on_signal(signum: int, frame: object) -> None:
        stop["now"] = True

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    opts = args.zenoh
    with Transport(opts):
        # The launcher waits for this line before it starts the nodes (--netns).
        print(f"[router] listening on {', '.join(opts.listen)}", file=sys.stderr, flush=True)
        while not stop["now"]:
            time.sleep(0.1)
    return 0
