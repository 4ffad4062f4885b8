"""Shared fixtures: the shipped examples and helpers to run the real CLI."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = ROOT / "examples"


def example(name: str) -> Path:
    return EXAMPLES / f"{name}.toml"


def run_fdo(
    *args: str, timeout: float = 120, cwd: Path | None = None
) -> subprocess.CompletedProcess[str]:
    """Run the real ``fdo`` console script (a fresh process), capturing its output."""
    exe = Path(sys.executable).parent / "fdo"
    env = dict(os.environ, COLUMNS="200")
    return subprocess.run(
        [str(exe), *args], capture_output=True, text=True, timeout=timeout, cwd=cwd, env=env
    )


@pytest.fixture
def paper() -> Path:
    return example("paper")
