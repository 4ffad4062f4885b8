"""Does this environment hold exactly the lock's versions? (``make test-latest``)

``python -m tools.same_as_lock requirements/dev.lock``: compares every installed distribution
that the lock pins for this interpreter (its environment markers evaluated here) with the
lock, prints each one that differs (``name: locked X, installed Y``, or one the lock does not
name) and exits 1 if any does, 0 if none: then the newest allowed releases are the locked
ones, and the pinned suite has already tested them. fdo itself is not compared.
"""

from __future__ import annotations

import re
import sys
from importlib import metadata
from pathlib import Path

from packaging.markers import Marker

__all__ = ["differences", "locked", "main"]

_PIN = re.compile(r"^([A-Za-z0-9][A-Za-z0-9._-]*)==([^\s;]+)\s*(?:;\s*(.+))?$")


def _norm(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def locked(text: str) -> dict[str, str]:
    """``name -> version`` of the lock's pins whose markers hold for this interpreter."""
    pins: dict[str, str] = {}
    for line in text.splitlines():
        m = _PIN.match(line.strip())
        if m is None:
            continue
        name, version, marker = m.groups()
        if marker is None or Marker(marker).evaluate():
            pins[_norm(name)] = version
    return pins


def differences(pins: dict[str, str]) -> list[str]:
    """What differs between the installed distributions and ``pins``, one line each."""
    out = []
    for dist in metadata.distributions():
        name = _norm(dist.metadata["Name"])
        if name == "fdo":
            continue
        if name not in pins:
            out.append(f"{name}: not in the lock, installed {dist.version}")
        elif dist.version != pins[name]:
            out.append(f"{name}: locked {pins[name]}, installed {dist.version}")
    return sorted(out)


def main(argv: list[str]) -> int:
    if len(argv) != 1:
        print("usage: python -m tools.same_as_lock LOCKFILE", file=sys.stderr)
        return 2
    diff = differences(locked(Path(argv[0]).read_text()))
    for line in diff:
        print(line)
    return 1 if diff else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
