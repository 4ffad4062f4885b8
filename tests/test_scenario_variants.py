"""Variants of a loaded scenario: immutable, changed by value, validated like the file."""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path

import pytest

from fdo.config.scenario import load_scenario
from fdo.config.tomlwrite import dumps
from fdo.errors import InputError
from tests.helpers import edge, example, short, short_file, variant_file


def test_a_loaded_scenario_cannot_be_changed_in_place() -> None:
    sc = load_scenario(example("paper"))
    with pytest.raises(dataclasses.FrozenInstanceError):
        sc.duration = 1.0  # type: ignore[misc]


def test_with_duration_changes_the_run_and_its_document(tmp_path: Path) -> None:
    sc = load_scenario(example("paper"))
    s2 = sc.with_duration(2.0)
    assert (s2.duration, s2.K, sc.duration) == (2.0, 2001, 5.0)
    assert s2.doc["plant"]["duration"] == 2.0 and sc.doc["plant"]["duration"] == 5.0
    # The document written back is the shortened scenario.
    p = tmp_path / "s.toml"
    p.write_text(dumps(s2.doc))
    assert load_scenario(p).duration == 2.0


@pytest.mark.parametrize(
    ("seconds", "match"),
    [
        (0.0, "plant.duration: expected a number > 0"),
        (2.0005, "plant.duration: expected a whole multiple of plant.dt = 0.001"),
        (1.0, "plant.duration: expected more than observer.t_delta = 1"),
    ],
)
def test_with_duration_checks_what_loading_checks(seconds: float, match: str) -> None:
    with pytest.raises(InputError, match=match):
        load_scenario(example("paper")).with_duration(seconds)


def test_helpers_edit_values_not_text(tmp_path: Path) -> None:
    assert short("paper", 1.5, seed=3).system.seed == 3
    sc = short_file(tmp_path, "ring-multihop", 1.6, {"network": {"edge": [edge(4, 1, loss=0.2)]}})
    assert sc.duration == 1.6 and sc.netem.edges[(4, 1)].loss == 0.2
    # Edits the format does not know fail at load time instead of changing nothing.
    bad = variant_file(tmp_path, "paper", 2.0, {"plant": {"durration": 1.0}})
    with pytest.raises(InputError, match=r"plant.durration: unknown key \(did you mean"):
        load_scenario(bad)
    assert tomllib.loads(bad.read_text())["plant"]["duration"] == 2.0
