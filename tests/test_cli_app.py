"""The ``fdo`` command line: every command reachable, each importing only what it needs."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from fdo.cli.app import COMMANDS
from tests.helpers import run_fdo, short_file

# What only the network commands use (with fdo.net): a run in process must not import it.
NETWORK = ("zenoh", "cryptography", "psutil", "prometheus_client")


def test_help_lists_every_command_in_order() -> None:
    r = run_fdo("--help")
    assert r.returncode == 0, r.stderr
    listed = [
        line.split()[1]
        for line in r.stdout.splitlines()
        if line.startswith("│ ") and len(line.split()) > 1 and line.split()[1] in COMMANDS
    ]
    assert listed == list(COMMANDS)
    for name in COMMANDS:  # each one loads and has its own help
        r = run_fdo(name, "--help")
        assert r.returncode == 0 and "Usage: fdo " + name in r.stdout, (name, r.stderr)


def _network_modules(*argv: str) -> tuple[int, list[str]]:
    """Run ``fdo ARGV`` in a fresh interpreter: its exit code, and the network modules it
    had imported by its exit."""
    code = (
        "import atexit, json, sys\n"
        f"net = {NETWORK!r}\n"
        "atexit.register(lambda: print(json.dumps(sorted(m for m in sys.modules "
        "if m.split('.')[0] in net or m.split('.')[:2] == ['fdo', 'net']))))\n"
        f"sys.argv = ['fdo', *{list(argv)!r}]\n"
        "from fdo.cli.app import main\n"
        "main()\n"
    )
    r = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=False
    )
    return r.returncode, json.loads(r.stdout.splitlines()[-1])


def test_simulate_imports_nothing_of_the_network(tmp_path: Path) -> None:
    sc = short_file(tmp_path, "paper", 1.2)
    out = tmp_path / "run"
    code, mods = _network_modules("simulate", str(sc.path), "-o", str(out), "--no-figures")
    assert code == 0 and (out / "metrics.json").is_file()
    assert mods == []
    # ... which the check would see: a network command imports them.
    code, mods = _network_modules("swarm", "up", str(sc.path), "-o", str(out), "--clock", "x")
    assert code == 2 and "fdo.net.launcher" in mods and "zenoh" in mods
