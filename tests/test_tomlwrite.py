"""The TOML writer: ``tomllib.loads(dumps(doc)) == doc`` for every shipped example, and more."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import pytest

from fdo.config.scenario import load_scenario
from fdo.config.tomlwrite import dumps
from tests.helpers import EXAMPLES

EXAMPLE_FILES = sorted(EXAMPLES.glob("*.toml"))


def test_there_are_examples() -> None:
    assert len(EXAMPLE_FILES) >= 5


@pytest.mark.parametrize("path", EXAMPLE_FILES, ids=lambda p: p.stem)
def test_every_example_round_trips(path: Path, tmp_path: Path) -> None:
    doc = tomllib.loads(path.read_text())
    text = dumps(doc)
    assert tomllib.loads(text) == doc
    # ... and the written file is the same scenario once loaded.
    out = tmp_path / path.name
    out.write_text(text)
    a, b = load_scenario(path), load_scenario(out)
    assert a.doc == b.doc and a.duration == b.duration and (a.A == b.A).all()


def test_awkward_values_round_trip() -> None:
    doc = {
        "name": 'quote " backslash \\ newline \n end',
        "flag": True,
        "big": 10**15,
        "tiny": 1e-300,
        "third": 1 / 3,
        "neg": -0.0,
        "inf": math.inf,
        "section": {"inline": {"profile": "constant", "value": 0.27}, "list": [1, 2.5]},
        "rows": [{"src": 1, "dst": 2}, {"src": 2, "dst": 1, "delay": {"profile": "trace"}}],
        "deep": {"mid": {"leaf": [[1.0, 2.0], [3.0, 4.0]]}},
    }
    back = tomllib.loads(dumps(doc))
    assert back == doc
    assert math.copysign(1.0, back["neg"]) == -1.0


def test_nan_is_written_and_other_types_are_refused() -> None:
    assert math.isnan(tomllib.loads(dumps({"x": math.nan}))["x"])
    with pytest.raises(TypeError, match="cannot write"):
        dumps({"x": (1, 2)})
