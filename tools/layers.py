"""Check the import contracts of ``[tool.importlinter]``: ``python -m tools.layers``.

import-linter builds its graph from the files under the package's folder, but in a checkout
``fdo.agent``, ``fdo.plant``, ``fdo.netem`` and ``fdo.topology`` are the top-level folders
that ``package-dir`` maps (the editable install resolves them at import time, which a file
walk does not see). So it runs on the view of the package as the wheel lays it out, the one
``tools.typecheck`` makes (hard links in ``build/typecheck``), from a process whose working
directory is that view: there ``import fdo`` is the whole package.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from tools.typecheck import ROOT, VIEW, stage


def main(argv: list[str]) -> int:
    stage()
    lint = Path(sys.executable).with_name("lint-imports")
    cmd = [str(lint), "--no-logo", "--no-cache", str(ROOT / "pyproject.toml"), *argv]
    return subprocess.run(cmd, cwd=VIEW).returncode


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
