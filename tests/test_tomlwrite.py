"""The TOML writer: what it writes reads back as the document it was given, and a written
scenario loads as the same scenario."""

from __future__ import annotations

import dataclasses
import math
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fdo.config.scenario import MAX_MAGNITUDE, Scenario, load_scenario
from fdo.config.tomlwrite import dumps
from tests.helpers import EXAMPLES, example

EXAMPLE_FILES = sorted(EXAMPLES.glob("*.toml"))


def same(a: Any, b: Any) -> bool:
    """Equal and of one type all the way down: ``1`` is not ``1.0``, ``-0.0`` is not ``0.0``,
    NaN is NaN; arrays by value, dataclasses field by field."""
    if type(a) is not type(b):
        return False
    if isinstance(a, float):
        return (math.isnan(a) and math.isnan(b)) or (
            a == b and math.copysign(1.0, a) == math.copysign(1.0, b)
        )
    if isinstance(a, np.ndarray):
        return a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b, equal_nan=True)
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if isinstance(a, list | tuple):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b, strict=True))
    if dataclasses.is_dataclass(a) and not isinstance(a, type):
        return all(same(getattr(a, f.name), getattr(b, f.name)) for f in dataclasses.fields(a))
    return bool(a == b)


def same_scenario(a: Scenario, b: Scenario) -> bool:
    """Every field equal but where the file was and its bytes' hash."""
    return all(
        same(getattr(a, f.name), getattr(b, f.name))
        for f in dataclasses.fields(Scenario)
        if f.name not in ("path", "hash", "warnings")
    )


def test_same_tells_apart_what_toml_tells_apart() -> None:
    assert same({"a": [1, 2.5, "x"]}, {"a": [1, 2.5, "x"]})
    assert same(math.nan, math.nan)
    assert not same(1, 1.0)
    assert not same(0.0, -0.0)
    assert not same({"a": 1}, {"a": 1, "b": 2})
    assert not same(np.zeros(2), np.zeros(3))
    a = load_scenario(example("paper"))
    assert same_scenario(a, load_scenario(example("paper")))
    assert not same_scenario(a, a.with_duration(2 * a.duration))
    other = dataclasses.replace(a.system, seed=a.system.seed + 1)
    assert not same_scenario(a, dataclasses.replace(a, system=other))


@pytest.mark.parametrize("path", EXAMPLE_FILES, ids=lambda p: p.stem)
def test_every_example_round_trips(path: Path, tmp_path: Path) -> None:
    """File -> doc -> text -> doc is the identity, and the written file is the same scenario."""
    doc = tomllib.loads(path.read_text())
    text = dumps(doc)
    assert same(tomllib.loads(text), doc)
    out = tmp_path / path.name
    out.write_text(text)
    assert same_scenario(load_scenario(path), load_scenario(out))


# --- any document -----------------------------------------------------------------------

#: Keys of any text: the writer quotes those that are not bare keys.
keys = st.text(min_size=1, max_size=8)
leaves = (
    st.text(max_size=12)
    | st.booleans()
    | st.integers(min_value=-(2**63), max_value=2**63 - 1)
    | st.floats(allow_nan=True, allow_infinity=True)
)
values = st.recursive(
    leaves,
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(keys, inner, max_size=4),
    max_leaves=12,
)
tables = st.dictionaries(keys, values, max_size=4)
documents = st.dictionaries(
    keys, values | tables | st.lists(tables, min_size=1, max_size=3), max_size=5
)


@settings(max_examples=300, deadline=None)
@given(documents)
def test_any_document_round_trips(doc: dict[str, Any]) -> None:
    assert same(tomllib.loads(dumps(doc)), doc)


def test_awkward_values_round_trip() -> None:
    """The cases a writer gets wrong: escapes, control characters, quoted keys, float forms."""
    doc = {
        "name": 'quote " backslash \\ newline \n cr \r tab \t nul \x00 del \x7f esc \x1b end',
        "a key.with dots": {"and = signs": 1, "": "empty key"},
        "flag": True,
        "big": 10**15,
        "tiny": 1e-300,
        "subnormal": 5e-324,
        "huge": 1.7976931348623157e308,
        "third": 1 / 3,
        "whole": 1e16,
        "neg": -0.0,
        "inf": math.inf,
        "section": {"inline": {"profile": "constant", "value": 0.27}, "list": [1, 2.5]},
        "rows": [{"src": 1, "dst": 2}, {"src": 2, "dst": 1, "delay": {"profile": "trace"}}],
        "deep": {"mid": {"leaf": [[1.0, 2.0], [3.0, 4.0]]}},
    }
    assert same(tomllib.loads(dumps(doc)), doc)


def test_nan_is_written_and_other_types_are_refused() -> None:
    assert math.isnan(tomllib.loads(dumps({"x": math.nan}))["x"])
    with pytest.raises(TypeError, match="cannot write"):
        dumps({"x": (1, 2)})


# --- a scenario with awkward text and numbers --------------------------------------------

#: Numbers a scenario accepts anywhere: 0, or a magnitude within [1 / MAX, MAX].
magnitudes = st.floats(min_value=1 / MAX_MAGNITUDE, max_value=MAX_MAGNITUDE)
numbers = st.just(0.0) | magnitudes | magnitudes.map(lambda x: -x)


@settings(
    max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    name=st.text(min_size=1), description=st.text(), x0=st.lists(numbers, min_size=6, max_size=6)
)
def test_a_scenario_with_any_name_and_start_round_trips(
    tmp_path: Path, name: str, description: str, x0: list[float]
) -> None:
    """The paper example renamed and restarted: loading the written file gives the same
    scenario, with the name, description and ``x0`` to the last bit."""
    doc = tomllib.loads(example("paper").read_text())
    doc["name"], doc["description"] = name, description
    doc["plant"]["x0"] = x0
    first, second = tmp_path / "first.toml", tmp_path / "second.toml"
    first.write_text(dumps(doc))
    a = load_scenario(first)
    second.write_text(dumps(a.doc))
    b = load_scenario(second)
    assert (a.name, a.description) == (name, description)
    assert same(a.x0, np.asarray(x0, dtype=np.float64))
    assert same_scenario(a, b)
