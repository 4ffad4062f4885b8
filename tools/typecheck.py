"""Type-check the package as the wheel lays it out: ``python -m tools.typecheck [mypy args]``.

mypy follows file paths, not ``package-dir``: in a checkout ``fdo.agent`` is the top-level
folder ``agent/``. The package's sources are laid out under ``build/typecheck/fdo/`` as the
wheel lays them, by hard links (:func:`fdo.compiled.stage`, the same view mypyc compiles), and
mypy runs on that view; its messages name the files of the checkout again.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

from fdo import compiled

ROOT = Path(__file__).resolve().parents[1]
VIEW = ROOT / "build" / "typecheck"


def stage() -> dict[str, Path]:
    """Lay the package out under :data:`VIEW` as the wheel does; its files by staged path.

    Files the checkout no longer has leave the view too (a stale module would be checked).
    """
    tree = compiled.stage(VIEW)
    for p in sorted((VIEW / "fdo").rglob("*.py"), reverse=True):
        if p.relative_to(VIEW).as_posix() not in tree:
            p.unlink()
    for d in sorted((VIEW / "fdo").rglob("*"), reverse=True):
        if d.is_dir() and not any(d.iterdir()):
            shutil.rmtree(d)
    return tree


def main(argv: list[str]) -> int:
    tree = stage()
    back = {f"build/typecheck/{rel}": p.relative_to(ROOT).as_posix() for rel, p in tree.items()}
    r = subprocess.run(
        [sys.executable, "-m", "mypy", *argv], cwd=ROOT, capture_output=True, text=True
    )
    for stream, text in ((sys.stdout, r.stdout), (sys.stderr, r.stderr)):
        for line in text.splitlines(keepends=True):
            head, sep, tail = line.partition(":")
            stream.write(back.get(head, head) + sep + tail)
    return r.returncode


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
