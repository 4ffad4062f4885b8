"""``python -m fdo.engine.worker FDS``: one group of ``fdo simulate --workers`` in a child.

A module of its own, so that :mod:`fdo.engine.parallel` may be compiled (:mod:`fdo.compiled`):
``python -m`` runs only source modules.
"""

import sys

from fdo.engine.parallel import child

if __name__ == "__main__":
    sys.exit(child(sys.argv[1]))
