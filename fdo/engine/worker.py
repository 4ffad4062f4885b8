"""``python -m fdo.engine.worker FDS``: one group of ``fdo simulate --workers`` in a child.

A module of its own, so that :mod:`fdo.engine.parallel` may be compiled (:mod:`fdo.compiled`):
``python -m`` runs only source modules.
"""

import os
import sys

from fdo.engine.parallel import child

if __name__ == "__main__":
    status = child(sys.argv[1])
    # The result is on the socket and the socket closed: the caller waits for this exit, and
    # the interpreter's teardown (numpy, scipy and the run's objects) would only add to that.
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(status)
