"""The ``[baselines.*]`` options, declared once: name, kind, default and meaning.

The methods read their values through these declarations (:func:`number_option` and friends
take the default from here) and the scenario schema is built from them
(``fdo.config.scenario.SCHEMA["baselines"]``), so an option exists in exactly one place. This
module is light on purpose (numpy only): the scenario loader imports it without paying for the
baselines' scipy imports.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from fdo.types import Array

__all__ = [
    "FINITE_TIME",
    "HOLDS",
    "KALMAN",
    "LUENBERGER",
    "SECTIONS",
    "Option",
    "hold_option",
    "number_option",
    "option_error",
    "pole_set",
    "poles_option",
    "schema",
    "x0_range_option",
]

#: How a neighbour's newest estimate is carried over a step: along its slope, or held.
HOLDS = ("linear", "zero")


@dataclass(frozen=True)
class Option:
    """One ``[baselines.<section>]`` key.

    ``kind`` is a leaf kind of the scenario schema (``"num"``, ``"vector"``, ``"str"``);
    ``default`` is ``None`` when the default is derived from another option or from the
    scenario (the method says how, in ``doc``).
    """

    name: str
    kind: str
    default: Any
    doc: str


def _table(*options: Option) -> dict[str, Option]:
    return {o.name: o for o in options}


_POLES = Option(
    "poles",
    "vector",
    (-2.0, -6.0),
    "observer poles; a list of two [first, last] is spread evenly over each agent's n_i",
)
_X0_RANGE = Option("x0_range", "num", 0.0, "x_hat_i(0) uniform in [-r, r] (0: start from zero)")
_HOLD = Option("hold", "str", HOLDS[0], f"neighbour estimate over a step: {', '.join(HOLDS)}")

#: Han et al.'s observer (``fdo.agent.baselines.luenberger``).
LUENBERGER = _table(
    _POLES,
    Option("k", "num", 10.0, "scale of P_io in P_i = T_i^T diag(k P_io, I) T_i"),
    Option("gamma", "num", 5.0, "consensus gain gamma"),
    _X0_RANGE,
    _HOLD,
)

#: The finite-time baseline (``fdo.agent.baselines.finite_time``).
FINITE_TIME = _table(
    Option("alpha", "num", 0.95, "homogeneity exponent of the output injection, in (0, 1]"),
    Option("beta", "num", None, "sign-power of the consensus, in (0, 1] (default: alpha)"),
    _POLES,
    Option("gamma", "num", 5.0, "consensus gain gamma"),
    _X0_RANGE,
    _HOLD,
)

#: The centralised Kalman reference (``fdo.agent.kalman``; defaults follow the scenario's noise).
KALMAN = _table(
    Option("q", "num", None, "process noise variance per sample (default from noise.process)"),
    Option("r", "num", None, "output noise variance (default from noise.output)"),
)

#: Every ``[baselines.<section>]`` table a scenario may hold.
SECTIONS: dict[str, dict[str, Option]] = {
    "luenberger": LUENBERGER,
    "finite_time": FINITE_TIME,
    "kalman": KALMAN,
}


def schema() -> dict[str, dict[str, str]]:
    """The ``baselines`` part of the scenario schema: section -> option -> leaf kind."""
    return {sec: {o.name: o.kind for o in opts.values()} for sec, opts in SECTIONS.items()}


# --- reading and checking values -----------------------------------------------------------


def option_error(section: str, key: str, expected: str, found: object) -> ValueError:
    """The error the shell turns into ``baselines.<section>.<key>: expected ..., found ...``."""
    return ValueError(f"baselines.{section}.{key}: expected {expected}, found {found!r}")


def number_option(
    opts: dict[str, Any],
    section: str,
    key: str,
    low: float,
    high: float,
    default: float | None = None,
) -> float:
    """A number in ``(low, high]``; the declared default unless ``default`` overrides it.

    Parameters
    ----------
    opts : the scenario's ``[baselines.<section>]`` table.
    section, key : which option (it must be declared in :data:`SECTIONS`).
    low, high : the open lower and closed upper bound.
    default : the value when ``opts`` lacks ``key``, for options whose declared default is
        derived (``None`` in the declaration); otherwise the declaration's default.

    Returns
    -------
    The value as a float.
    """
    declared = SECTIONS[section][key].default
    raw = opts.get(key, declared if default is None else default)
    v = float(raw)
    if not (np.isfinite(v) and low < v <= high):
        rng = f"a number > {low:g}" if high == np.inf else f"a number in ({low:g}, {high:g}]"
        raise option_error(section, key, rng, raw)
    return v


def x0_range_option(opts: dict[str, Any], section: str) -> float:
    """``x0_range``: a number ``>= 0``."""
    raw = opts.get("x0_range", SECTIONS[section]["x0_range"].default)
    r = float(raw)
    if not (np.isfinite(r) and r >= 0):
        raise option_error(section, "x0_range", "a number >= 0", raw)
    return r


def hold_option(opts: dict[str, Any], section: str) -> str:
    """``hold``: one of :data:`HOLDS`."""
    h = opts.get("hold", SECTIONS[section]["hold"].default)
    if h not in HOLDS:
        raise option_error(section, "hold", f"one of {', '.join(HOLDS)}", h)
    return str(h)


def poles_option(opts: dict[str, Any], section: str) -> Sequence[float]:
    """``poles`` as given (:func:`pole_set` checks them per agent)."""
    return opts.get("poles", SECTIONS[section]["poles"].default)  # type: ignore[no-any-return]


def pole_set(poles: Sequence[float], count: int, section: str) -> Array:
    """The ``count`` poles to place.

    The first ``count`` values when there are enough; a list of two, ``[first, last]``, is
    spread evenly (``linspace(first, last, count)``).

    Parameters
    ----------
    poles : the ``poles`` option.
    count : how many to place (an agent's ``n_i``, or a chain's order ``r``).
    section : the option's section, for the error.

    Returns
    -------
    ``count`` distinct negative poles.
    """
    p = np.asarray(poles, dtype=np.float64)
    if p.ndim != 1 or p.size == 0 or not np.all(np.isfinite(p)) or np.any(p >= 0):
        raise option_error(section, "poles", "a list of negative numbers", list(poles))
    if p.size >= count:
        out = p[:count]
    elif p.size == 2:
        out = np.linspace(p[0], p[1], count)
    else:
        raise option_error(
            section, "poles", f"at least {count} values, or two [first, last]", list(poles)
        )
    if np.unique(out).size != out.size:
        raise option_error(section, "poles", "distinct values", list(poles))
    return np.asarray(out, dtype=np.float64)
