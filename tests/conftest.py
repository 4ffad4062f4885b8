"""Shared fixtures (helpers that tests import live in tests/helpers.py).

Property tests draw the same examples on every run (``derandomize``): a clean clone's CI
then checks what was checked here, not a new random draw. To explore with fresh draws, run
``pytest --hypothesis-profile=explore``.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from hypothesis import settings

from tests.helpers import example

settings.register_profile("fdo", derandomize=True)
settings.register_profile("explore", derandomize=False)
settings.load_profile("fdo")


@pytest.fixture
def paper() -> Path:
    return example("paper")
