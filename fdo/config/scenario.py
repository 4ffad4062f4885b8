"""Scenario files (TOML): one file describes a whole experiment.

Loading validates everything a run depends on and raises :class:`InputError` with one line
naming the file and the field, what was expected and what was found. Field names are the
contract of the scenario format (see ``examples/paper.toml`` and ``docs/scenario.md``).
"""

from __future__ import annotations

import copy
import dataclasses
import difflib
import hashlib
import math
import sys
import tomllib
from collections.abc import Collection
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fdo.agent.baselines import options as baseline_options
from fdo.agent.core import SystemSpec, samples
from fdo.config.faults import FAULT_SCHEMA, Fault, parse_faults
from fdo.config.rate import RATE_SCHEMA, rate_policies
from fdo.errors import InputError
from fdo.netem import EdgeModel, Netem, make_profile
from fdo.netem.profiles import OPTIONAL_FIELDS, PROFILE_FIELDS, TEXT_FIELDS
from fdo.plant import Disturbance, Plant, Sensors
from fdo.topology.observability import (
    AgentObservability,
    agent_observability,
    observable_basis,
    unobservable_direction,
)
from fdo.types import Array, IntArray

# --- the schema ---------------------------------------------------------------------------
# A dict maps allowed keys to sub-schemas; a list means "array of tables of this schema";
# a string is a leaf kind checked by _leaf. "*" marks required keys.

# netem owns the profile fields; a profile table accepts any of them here, and _profile checks
# which belong to the chosen kind.
_PROFILE = {"profile": "str"} | {
    f: "str" if f in TEXT_FIELDS else "num" for fs in PROFILE_FIELDS.values() for f in fs
}
_NOISE = {"kind": "str", "bound": "num", "amplitude": "num", "omega": "num"}
SCHEMA: dict[str, Any] = {
    "name*": "str",
    "description": "str",
    "system*": {"A*": "matrix"},
    "agent*": [
        {"C*": "matrix", "omega": "vector", "omega_bar": "num", "name": "str", "send_every": "int"}
    ],
    "graph*": {"adjacency*": "matrix"},
    "observer*": {
        "t_delta*": "num",
        "omega*": "vector",
        "omega_bar*": "num",
        "interpolation": "str",
        "reconstruction": "str",
    },
    "plan": {"fuse": "bool"},
    "rate": RATE_SCHEMA,  # reduced-rate / event-triggered sending (config/rate.py)
    "network": {
        "tau_bar*": "num",
        "delay": _PROFILE,
        "loss": "num",
        "burst": "int",
        "edge": [{"src*": "int", "dst*": "int", "delay": _PROFILE, "loss": "num", "burst": "int"}],
    },
    "plant*": {"dt*": "num", "duration*": "num", "x0": "vector", "seed": "int"},
    "noise": {"output": _NOISE, "process": _NOISE},
    # Each method declares its options once (fdo.agent.baselines.options).
    "baselines": baseline_options.schema(),
    "fault": FAULT_SCHEMA,  # the fault schedule (config/faults.py)
}
INTERPOLATIONS = ("linear", "cubic")
RECONSTRUCTIONS = ("fresh", "fixed-lag")
#: The longest run (plant.duration / plant.dt): its trajectory alone is n floats per sample.
MAX_SAMPLES = 10**7
#: Largest magnitude of any number in a scenario (and 1 / it the smallest non-zero one): the
#: squares and products the observers form must stay within float64 (1e308).
MAX_MAGNITUDE = 1e100
#: Largest growth of the plant's state over a run, ``max Re eig(A) * duration``: e^100 on
#: top of a state of MAX_MAGNITUDE keeps the squares of its norm within float64.
MAX_GROWTH = 100.0
#: Largest condition number of the kernel's Gamma(t_delta) (float64 has 16 digits).
MAX_COND_GAMMA = 1e13


@dataclass(frozen=True)
class OutputNoise:
    """The scenario's ``[noise.output]``: ``d_y`` uniform in ``[-bound, bound]`` on every output.

    Settings only; :class:`fdo.plant.OutputNoiseStream` draws the values.
    """

    bound: float = 0.0


#: The process disturbance d_x of a scenario is the plant's Disturbance (none | sine | uniform).
ProcessNoise = Disturbance


@dataclass(frozen=True)
class Scenario:
    """A validated experiment (immutable: variants are made by :meth:`with_duration` or
    ``dataclasses.replace``, never by editing a loaded one or the file's text).

    ``system`` is what the estimator cores see (the linear system, the graph, the kernels'
    and the baselines' parameters, the sending policies); the rest is the experiment around
    it: the emulated network, the run's length and start, the noise and the fault schedule.
    A variant of the system is ``dataclasses.replace(sc, system=dataclasses.replace(
    sc.system, ...))``.
    """

    name: str
    path: Path
    hash: str
    system: SystemSpec
    netem: Netem
    duration: float
    x0: Array
    output_noise: OutputNoise
    process_noise: ProcessNoise
    description: str = ""
    warnings: list[str] = field(default_factory=list)
    doc: dict[str, Any] = field(default_factory=dict)  # the file as parsed (to derive variants)
    fuse: bool = False  # [plan] fuse: more rows than the minimum, weighted least squares
    faults: tuple[Fault, ...] = ()  # [[fault]]: the fault schedule, by time (config/faults.py)

    def with_duration(self, seconds: float) -> Scenario:
        """This scenario run for ``seconds`` instead, checked as ``plant.duration`` is on loading.

        ``doc`` follows (``dumps(sc.doc)`` writes the shortened file); ``path`` and ``hash``
        still name the file it was loaded from.

        Parameters
        ----------
        seconds : the new ``plant.duration``, a positive multiple of ``dt`` above ``t_delta``.

        Returns
        -------
        A new :class:`Scenario`; this one is unchanged.
        """
        ctx = _Ctx(str(self.path))
        sys_ = self.system
        _positive(ctx, "plant.duration", seconds)
        _multiple_of(ctx, "plant.duration", seconds, sys_.dt)
        if sys_.t_delta >= seconds:
            raise ctx.fail(
                "plant.duration", f"more than observer.t_delta = {sys_.t_delta:g}", seconds
            )
        doc = copy.deepcopy(self.doc)
        doc.setdefault("plant", {})["duration"] = float(seconds)
        return dataclasses.replace(self, duration=float(seconds), doc=doc)

    @property
    def K(self) -> int:
        """Number of samples, ``t_k = k dt`` for ``k = 0 .. K-1`` (both ends of the run)."""
        return samples(self.duration, self.system.dt) + 1

    @property
    def fixed_time(self) -> float:
        """The fixed-time bound: ``t_delta + tau_bar + (m - 1) dt`` with ``m`` the largest gap
        between an agent's sends (``send_every``, or the heartbeat when event-triggered)."""
        sys_ = self.system
        gap = max((p.max_gap for p in sys_.rate), default=1)
        return sys_.t_delta + sys_.tau_bar + (gap - 1) * sys_.dt

    @property
    def noisy(self) -> bool:
        """Whether the run has output or process noise."""
        return self.output_noise.bound > 0 or self.process_noise.kind != "none"

    def plant(self) -> Plant:
        """The plant of the run (``x0``, the process noise, the system's seed)."""
        sys_ = self.system
        return Plant(sys_.A, sys_.dt, self.x0, self.process_noise, sys_.seed)

    def sensors(self) -> Sensors:
        """The agents' sensors (the output noise, the system's seed)."""
        return Sensors(self.system.C, self.output_noise.bound, self.system.seed)


# --- generic checks ---------------------------------------------------------------------


class _Ctx:
    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, fld: str, expected: str, found: object) -> InputError:
        return InputError(f"expected {expected}, found {found}", source=self.source, field=fld)


def _describe(v: object) -> str:
    if isinstance(v, bool):
        return f"boolean {str(v).lower()}"
    if isinstance(v, str):
        return f"string {v!r}"
    if isinstance(v, list):
        return f"a list of {len(v)}"
    if isinstance(v, dict):
        return "a table"
    return repr(v)


def _is_num(v: object) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _walk_finite(ctx: _Ctx, v: object, fld: str) -> None:
    """Every number of the file finite, and zero or within ``[1/MAX_MAGNITUDE, MAX_MAGNITUDE]``."""
    if isinstance(v, float) and not math.isfinite(v):
        raise ctx.fail(fld, "a finite number", v)
    if isinstance(v, int | float) and v != 0 and not 1 / MAX_MAGNITUDE <= abs(v) <= MAX_MAGNITUDE:
        raise ctx.fail(fld, f"0 or a magnitude in [{1 / MAX_MAGNITUDE:g}, {MAX_MAGNITUDE:g}]", v)
    if isinstance(v, dict):
        for k, x in v.items():
            _walk_finite(ctx, x, f"{fld}.{k}" if fld else k)
    elif isinstance(v, list):
        for i, x in enumerate(v):  # [[tables]] count from 1 (as _check does), arrays from 0
            _walk_finite(ctx, x, f"{fld}[{i + 1 if isinstance(x, dict) else i}]")


def _leaf(ctx: _Ctx, kind: str, v: object, fld: str) -> None:
    if kind == "str" and not isinstance(v, str):
        raise ctx.fail(fld, "a string", _describe(v))
    if kind == "num" and not _is_num(v):
        raise ctx.fail(fld, "a number", _describe(v))
    if kind == "bool" and not isinstance(v, bool):
        raise ctx.fail(fld, "true or false", _describe(v))
    if kind == "int" and not (isinstance(v, int) and not isinstance(v, bool)):
        raise ctx.fail(fld, "an integer", _describe(v))
    if kind == "vector" and (not isinstance(v, list) or not v or not all(_is_num(x) for x in v)):
        raise ctx.fail(fld, "a non-empty list of numbers", _describe(v))
    if kind == "matrix":
        if not isinstance(v, list) or not v or not all(isinstance(r, list) for r in v):
            raise ctx.fail(fld, "a matrix (a non-empty list of rows)", _describe(v))
        widths = {len(r) for r in v}
        if len(widths) != 1 or 0 in widths:
            raise ctx.fail(fld, "rows of one non-zero length", f"row lengths {sorted(widths)}")
        for i, r in enumerate(v):
            for j, x in enumerate(r):
                if not _is_num(x):
                    raise ctx.fail(f"{fld}[{i}][{j}]", "a number", _describe(x))


def _check(ctx: _Ctx, schema: Any, v: object, fld: str) -> None:
    if isinstance(schema, str):
        _leaf(ctx, schema, v, fld)
        return
    if isinstance(schema, list):
        if not isinstance(v, list) or not all(isinstance(x, dict) for x in v):
            raise ctx.fail(fld, f"an array of tables ([[{fld}]])", _describe(v))
        for i, x in enumerate(v):
            _check(ctx, schema[0], x, f"{fld}[{i + 1}]")
        return
    if not isinstance(v, dict):
        raise ctx.fail(fld, "a table", _describe(v))
    keys = {k.rstrip("*"): k.endswith("*") for k in schema}
    for k in v:
        if k not in keys:
            close = difflib.get_close_matches(k, list(keys), n=1)
            hint = f" (did you mean '{close[0]}'?)" if close else ""
            where = f"{fld}.{k}" if fld else k
            raise InputError(f"unknown key{hint}", source=ctx.source, field=where)
    for k, required in keys.items():
        where = f"{fld}.{k}" if fld else k
        if k not in v:
            if required:
                raise ctx.fail(where, "this key to be present", "nothing")
            continue
        _check(ctx, schema[k + "*" if required else k], v[k], where)


def _positive(ctx: _Ctx, fld: str, v: float, allow_zero: bool = False) -> None:
    if not (v > 0 or (allow_zero and v == 0)):
        raise ctx.fail(fld, "a number >= 0" if allow_zero else "a number > 0", v)


def _multiple_of(ctx: _Ctx, fld: str, v: float, dt: float) -> None:
    q = v / dt
    if not q <= MAX_SAMPLES:  # also catches the inf of 1 / 5e-324
        raise ctx.fail(fld, f"at most {MAX_SAMPLES:.0e} samples of plant.dt = {dt:g}", f"{q:.3g}")
    if abs(q - round(q)) > 1e-6 * max(1.0, abs(q)):
        raise ctx.fail(fld, f"a whole multiple of plant.dt = {dt:g}", f"{v:g} = {q:.6g} dt")


def _omega(ctx: _Ctx, fld: str, omega: list[float], need: int) -> None:
    if len(omega) < need:
        raise ctx.fail(
            fld,
            f"at least {need} values (the largest channel order uses {need})",
            f"{len(omega)}",
        )
    for h, w in enumerate(omega):
        if not w > 0:
            raise ctx.fail(f"{fld}[{h}]", "a number > 0", w)
    if len(set(omega[:need])) != need:
        raise ctx.fail(fld, "distinct values", f"repeated values in {omega[:need]}")


def _profile(ctx: _Ctx, fld: str, spec: dict[str, Any], base: Path) -> Any:
    kind = spec.get("profile")
    if kind not in PROFILE_FIELDS:
        raise ctx.fail(f"{fld}.profile", f"one of {', '.join(PROFILE_FIELDS)}", _describe(kind))
    allowed = PROFILE_FIELDS[kind]
    for k in spec:
        if k != "profile" and k not in allowed:
            raise ctx.fail(f"{fld}.{k}", f"only {', '.join(allowed)} for profile '{kind}'", k)
    for k in allowed:
        if k not in spec and k not in OPTIONAL_FIELDS:
            raise ctx.fail(f"{fld}.{k}", f"this key for profile '{kind}'", "nothing")
    try:
        return make_profile(str(kind), spec, base)
    except (ValueError, OSError) as e:
        msg = str(e)
        sub, _, rest = msg.partition(": ")
        if rest and sub.isidentifier():
            raise InputError(rest, source=ctx.source, field=f"{fld}.{sub}") from None
        raise InputError(msg, source=ctx.source, field=fld) from None


# --- loading: one parser per section, called in the order the checks are documented -------


def load_scenario(path: Path | str, kernels_of: Collection[int] | None = None) -> Scenario:
    """Read and validate a scenario file.

    Each section has a parser of its own (``_system``, ``_agents``, ``_graph``, ``_plant``,
    ``_observer``, ``_network``, ``_noise``; ``[rate]`` and ``[[fault]]`` in
    :mod:`fdo.config.rate` and :mod:`fdo.config.faults`). The order they run in is part of
    the format: a file with several faults reports the first of that order.

    Parameters
    ----------
    path : the scenario file.
    kernels_of : the agents whose kernel parameters are checked against their observability
        (the costly part at scale); None checks every agent. A node process checks its own
        agent only: the launcher, ``fdo plan`` or ``fdo compose`` checked the whole file
        before the plan it runs was made.

    Returns
    -------
    The validated :class:`Scenario`.

    Raises
    ------
    InputError
        One line naming the file and the field.
    """
    path = Path(path)
    src = str(path)
    ctx = _Ctx(src)
    try:
        raw_bytes = path.read_bytes()
    except OSError as e:
        raise InputError(f"cannot read the file: {e.strerror}", source=src) from None
    try:
        doc = tomllib.loads(raw_bytes.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise InputError(f"malformed TOML: {e}", source=src) from None
    _walk_finite(ctx, doc, "")
    _check(ctx, SCHEMA, doc, "")

    A = _system(ctx, doc["system"])
    C, warnings = _agents(ctx, doc["agent"], A.shape[0])
    adjacency = _graph(ctx, doc["graph"], len(C))
    _observable(ctx, A, C)
    pl = _plant(ctx, doc["plant"], A.shape[0])
    kern = _observer(ctx, doc["observer"], doc["agent"], A, C, pl, kernels_of)
    tau_bar, netem = _network(ctx, doc.get("network", {"tau_bar": 0.0}), adjacency, pl, path)
    output_noise, process_noise = _noise(ctx, doc.get("noise", {}))

    system = SystemSpec(
        A=A,
        C=tuple(C),
        adjacency=adjacency,
        dt=pl.dt,
        t_delta=kern.t_delta,
        tau_bar=tau_bar,
        omega=tuple(tuple(w) for w in kern.omega),
        omega_bar=tuple(kern.omega_bar),
        interpolation=kern.interpolation,
        reconstruction=kern.reconstruction,
        baselines=dict(doc.get("baselines", {})),
        seed=pl.seed,
        rate=rate_policies(doc, src),
    )
    return Scenario(
        name=str(doc["name"]),
        path=path,
        hash=hashlib.sha256(raw_bytes).hexdigest()[:16],
        system=system,
        netem=netem,
        duration=pl.duration,
        x0=pl.x0,
        output_noise=output_noise,
        process_noise=process_noise,
        description=str(doc.get("description", "")),
        warnings=warnings,
        doc=doc,
        fuse=bool(doc.get("plan", {}).get("fuse", False)),
        faults=parse_faults(doc.get("fault", []), len(C), pl.duration, pl.dt, src),
    )


def _system(ctx: _Ctx, sec: dict[str, Any]) -> Array:
    """``[system]``: the state matrix ``A``, square."""
    A = np.asarray(sec["A"], dtype=np.float64)
    if A.shape[0] != A.shape[1]:
        raise ctx.fail("system.A", "a square matrix", f"{A.shape[0]}x{A.shape[1]}")
    return A


def _agents(ctx: _Ctx, agents: list[dict[str, Any]], n: int) -> tuple[list[Array], list[str]]:
    """``[[agent]]``: each agent's non-zero ``C_i`` of ``n`` columns, and a warning per pair of
    identical ones (the paper assumes they differ; a run still makes sense)."""
    if not agents:
        raise ctx.fail("agent", "at least one [[agent]]", "none")
    C: list[Array] = []
    for i, ag in enumerate(agents, 1):
        Ci = np.asarray(ag["C"], dtype=np.float64)
        if Ci.shape[1] != n:
            raise ctx.fail(f"agent[{i}].C", f"{n} columns (A is {n}x{n})", f"{Ci.shape[1]}")
        if not np.any(Ci):
            raise ctx.fail(f"agent[{i}].C", "a non-zero matrix", "all zeros")
        C.append(Ci)
    warnings = [
        f"{ctx.source}: agent[{i + 1}].C and agent[{j + 1}].C are identical "
        "(the paper assumes the C_i differ)"
        for i in range(len(C))
        for j in range(i + 1, len(C))
        if C[i].shape == C[j].shape and np.array_equal(C[i], C[j])
    ]
    return C, warnings


def _graph(ctx: _Ctx, sec: dict[str, Any], N: int) -> IntArray:
    """``[graph]``: the 0/1 ``N x N`` adjacency, without self-loops."""
    adjf = np.asarray(sec["adjacency"], dtype=np.float64)
    if adjf.shape != (N, N):
        raise ctx.fail(
            "graph.adjacency", f"{N}x{N} (one row per agent)", f"{adjf.shape[0]}x{adjf.shape[1]}"
        )
    for (i, j), a_ij in np.ndenumerate(adjf):
        if a_ij not in (0.0, 1.0):
            raise ctx.fail(f"graph.adjacency[{i}][{j}]", "0 or 1", a_ij)
    adjacency = adjf.astype(np.int64)
    if np.any(np.diag(adjacency)):
        k = int(np.flatnonzero(np.diag(adjacency))[0])
        raise ctx.fail(f"graph.adjacency[{k}][{k}]", "0 on the diagonal (no self-loops)", 1)
    return adjacency


def _observable(ctx: _Ctx, A: Array, C: list[Array]) -> None:
    """The agents together observe the whole state: ``(A, [C_1; ...; C_N])`` observable."""
    Ctot = np.vstack(C)
    try:
        with np.errstate(over="raise", invalid="raise"):
            rank = observable_basis(A, Ctot).shape[0]
    except (FloatingPointError, np.linalg.LinAlgError):
        big = float(np.max(np.abs(A)))
        raise ctx.fail("system.A", "entries whose products float64 can hold", big) from None
    if rank < A.shape[0]:
        direction = unobservable_direction(A, Ctot)
        vs = "[" + ", ".join(f"{x:.3g}" for x in direction) + "]"
        raise InputError(
            f"(A, C) is not observable: no agent sees the direction x = {vs}",
            source=ctx.source,
            field="agent[*].C",
        )


@dataclass(frozen=True)
class _PlantSection:
    dt: float
    duration: float
    seed: int
    x0: Array


def _plant(ctx: _Ctx, sec: dict[str, Any], n: int) -> _PlantSection:
    """``[plant]``: the sample period, the run's length (whole samples), the seed and ``x0``
    (drawn from the seed, uniform in ``[-1, 1]^n``, when the file gives none)."""
    dt = float(sec["dt"])
    _positive(ctx, "plant.dt", dt)
    duration = float(sec["duration"])
    _positive(ctx, "plant.duration", duration)
    _multiple_of(ctx, "plant.duration", duration, dt)
    seed = int(sec.get("seed", 0))
    if seed < 0:
        raise ctx.fail("plant.seed", "an integer >= 0", seed)
    x0: Array
    if "x0" in sec:
        x0 = np.asarray(sec["x0"], dtype=np.float64)
        if x0.shape != (n,):
            raise ctx.fail("plant.x0", f"{n} values", len(x0))
    else:
        x0 = np.asarray(np.random.default_rng(seed).uniform(-1.0, 1.0, n), dtype=np.float64)
    return _PlantSection(dt, duration, seed, x0)


@dataclass(frozen=True)
class _Kernels:
    t_delta: float
    omega: list[list[float]]
    omega_bar: list[float]
    interpolation: str
    reconstruction: str


def _observer(
    ctx: _Ctx,
    sec: dict[str, Any],
    agents: list[dict[str, Any]],
    A: Array,
    C: list[Array],
    pl: _PlantSection,
    kernels_of: Collection[int] | None,
) -> _Kernels:
    """``[observer]`` and each ``[[agent]]``'s own ``omega`` / ``omega_bar``: the kernels.

    The per-agent checks against the observability (enough distinct ``omega``, a
    ``Gamma(t_delta)`` invertible in float64) run for the agents of ``kernels_of`` (all when
    None); between the two comes the plant's growth over the run, which ``Gamma`` presumes.
    """
    dt = pl.dt
    t_delta = float(sec["t_delta"])
    _positive(ctx, "observer.t_delta", t_delta)
    _multiple_of(ctx, "observer.t_delta", t_delta, dt)
    if interpolation_raw(sec) == "cubic" and t_delta < 3 * dt * (1 - 1e-9):
        raise ctx.fail(
            "observer.t_delta", f"at least 3 dt = {3 * dt:g} (the cubic start-up)", t_delta
        )
    if t_delta >= pl.duration:
        raise ctx.fail("observer.t_delta", f"less than plant.duration = {pl.duration:g}", t_delta)
    omega_bar_default = float(sec["omega_bar"])
    _positive(ctx, "observer.omega_bar", omega_bar_default)
    interpolation = _one_of(ctx, "observer.interpolation", interpolation_raw(sec), INTERPOLATIONS)
    reconstruction = _one_of(
        ctx, "observer.reconstruction", str(sec.get("reconstruction", "fresh")), RECONSTRUCTIONS
    )
    omegas: list[list[float]] = []
    omega_bars: list[float] = []
    checked = range(1, len(agents) + 1) if kernels_of is None else kernels_of
    for i, (ag, Ci) in enumerate(zip(agents, C, strict=True), 1):
        if "omega" in ag:
            om, fld = [float(w) for w in ag["omega"]], f"agent[{i}].omega"
        else:
            om, fld = [float(w) for w in sec["omega"]], "observer.omega"
        if i in checked:
            _omega(ctx, fld, om, _representable(ctx, A, Ci, i).max_order)
        wb = float(ag.get("omega_bar", omega_bar_default))
        _positive(ctx, f"agent[{i}].omega_bar", wb)
        omegas.append(om)
        omega_bars.append(wb)

    _growth(ctx, A, pl.duration, dt)
    for i, (ag, Ci, om, wb) in enumerate(zip(agents, C, omegas, omega_bars, strict=True), 1):
        if i not in checked:
            continue
        own = "omega" in ag or "omega_bar" in ag
        fld = f"agent[{i}].omega_bar" if own else "observer.omega_bar"
        _gamma_conditioned(ctx, fld, A, Ci, i, om, wb, t_delta, dt, interpolation)
    return _Kernels(t_delta, omegas, omega_bars, interpolation, reconstruction)


def _one_of(ctx: _Ctx, fld: str, v: str, allowed: tuple[str, ...]) -> str:
    if v not in allowed:
        raise ctx.fail(fld, f"one of {', '.join(allowed)}", _describe(v))
    return v


def _network(
    ctx: _Ctx, sec: dict[str, Any], adjacency: IntArray, pl: _PlantSection, path: Path
) -> tuple[float, Netem]:
    """``[network]``: the delay bound ``tau_bar`` and the emulated links, a default model
    (delay profile, loss, burst) and ``[[network.edge]]`` overrides of graph edges.
    Profiles that read files name them relative to the scenario's folder."""
    dt = pl.dt
    tau_bar = float(sec["tau_bar"])
    _positive(ctx, "network.tau_bar", tau_bar, allow_zero=True)
    _multiple_of(ctx, "network.tau_bar", tau_bar, dt)
    base = path.parent
    loss = _loss(ctx, "network.loss", float(sec.get("loss", 0.0)))
    default_delay = (
        _profile(ctx, "network.delay", sec["delay"], base)
        if "delay" in sec
        else make_profile("constant", {"value": 0.0}, base)
    )
    burst = _burst(ctx, "network.burst", int(sec.get("burst", 1)))
    N = adjacency.shape[0]
    overrides: dict[tuple[int, int], EdgeModel] = {}
    for e_i, edge in enumerate(sec.get("edge", []), 1):
        fld = f"network.edge[{e_i}]"
        s, d = int(edge["src"]), int(edge["dst"])
        for key, node in (("src", s), ("dst", d)):
            if not 1 <= node <= N:
                raise ctx.fail(f"{fld}.{key}", f"an agent id in 1..{N}", node)
        if not adjacency[s - 1, d - 1]:
            raise ctx.fail(fld, "an edge of graph.adjacency", f"{s} -> {d}, which is not one")
        if (s, d) in overrides:
            raise ctx.fail(fld, "one override per edge", f"a second one for {s} -> {d}")
        el = _loss(ctx, f"{fld}.loss", float(edge.get("loss", loss)))
        eb = _burst(ctx, f"{fld}.burst", int(edge.get("burst", burst)))
        prof = (
            _profile(ctx, f"{fld}.delay", edge["delay"], base) if "delay" in edge else default_delay
        )
        overrides[(s, d)] = EdgeModel(prof, el, eb)
    return tau_bar, Netem(
        default=EdgeModel(default_delay, loss, burst), edges=overrides, seed=pl.seed
    )


def _loss(ctx: _Ctx, fld: str, p: float) -> float:
    if not 0 <= p < 1:
        raise ctx.fail(fld, "a probability in [0, 1)", p)
    return p


def _burst(ctx: _Ctx, fld: str, b: int) -> int:
    if not 1 <= b <= MAX_SAMPLES:
        raise ctx.fail(fld, f"a whole number of samples in 1..{MAX_SAMPLES}", b)
    return b


def _noise(ctx: _Ctx, sec: dict[str, Any]) -> tuple[OutputNoise, ProcessNoise]:
    """``[noise]``: ``output`` (on every ``y_i``) and ``process`` (the plant's ``d_x``)."""
    return (
        _output_noise(ctx, sec.get("output", {"kind": "none"})),
        _process_noise(ctx, sec.get("process", {"kind": "none"})),
    )


def _representable(ctx: _Ctx, A: Array, Ci: Array, i: int) -> AgentObservability:
    """Agent ``i``'s channels, provided float64 can hold them.

    The canonical coordinates are ``c A^q`` (``q`` up to the channel's order): with entries of
    A near 1e300 or 1e-300 they overflow or underflow, and every number after that is
    meaningless. Rank decisions themselves are scale-free (topology.observability.unit_rows).
    """
    try:
        # Underflow is harmless (a term below 1e-308 of an O(1) row); overflow is not.
        with np.errstate(over="raise", invalid="raise", divide="raise", under="ignore"):
            ob = agent_observability(A, Ci, i)
            ok = all(np.isfinite(c.T_alpha).all() and np.isfinite(c.a).all() for c in ob.channels)
    except FloatingPointError as e:
        ok, why = False, str(e).split(" encountered")[0]
    else:
        why = "non-finite values"
    if not ok:
        big = float(np.max(np.abs(A)))
        raise ctx.fail(
            f"agent[{i}].C",
            "canonical coordinates C_i A^q that float64 can hold (rescale the states)",
            f"{why} with max |A| = {big:.3g}",
        )
    return ob


def _growth(ctx: _Ctx, A: Array, duration: float, dt: float) -> None:
    """The plant's state must stay within float64 over the run, ``alpha(A) T <= MAX_GROWTH``,
    and the samples must resolve its fastest mode, ``max |lambda(A)| dt <= pi`` (Nyquist: the
    observers interpolate ``y`` between samples)."""
    try:
        lam = np.linalg.eigvals(A)
    except np.linalg.LinAlgError:
        lam = np.array([math.inf])
    alpha = float(np.max(lam.real))
    rho = float(np.max(np.abs(lam)))
    if not rho * dt <= math.pi:
        raise ctx.fail(
            "plant.dt",
            f"a sample period that resolves A's fastest mode (max |eig(A)| dt <= pi, here "
            f"dt <= {math.pi / rho:.3g})",
            f"dt = {dt:g} with max |eig(A)| = {rho:.3g}",
        )
    if not alpha * duration <= MAX_GROWTH:
        raise ctx.fail(
            "system.A",
            f"a plant that float64 can simulate for plant.duration = {duration:g} s "
            f"(max Re eig(A) * duration <= {MAX_GROWTH:g})",
            f"max Re eig(A) = {alpha:.3g}",
        )


def _gamma_conditioned(
    ctx: _Ctx,
    fld: str,
    A: Array,
    Ci: Array,
    i: int,
    omega: list[float],
    omega_bar: float,
    t_delta: float,
    dt: float,
    interpolation: str,
) -> None:
    """Each channel's ``Gamma(t_delta)`` must be invertible in float64 (the kernel solves it).

    ``Gamma`` is a sum of ``(1 - e^{-omega_bar t})^r``-type terms: for ``omega_bar t_delta``
    tiny (or ``omega`` huge) it is singular to working precision and ``z_hat`` cannot be had.
    """
    from fdo.agent.kernel import KernelChannel

    for ch in agent_observability(A, Ci, i).channels:
        try:
            with np.errstate(over="raise", invalid="raise", divide="raise", under="ignore"):
                kc = KernelChannel(ch.a, omega, omega_bar, dt, interpolation)
                # Gamma[h, q](t) = sum_k G[h, q, k] e^{-k omega_bar t} (agent.kernel).
                gamma = np.einsum("hqk,k->hq", kc.G, np.exp(-kc.kwbar * t_delta))
                cond = float(np.linalg.cond(gamma))
        except (FloatingPointError, np.linalg.LinAlgError):
            cond = math.inf
        if not cond <= MAX_COND_GAMMA:
            raise ctx.fail(
                fld,
                f"omega, omega_bar and t_delta for which Gamma(t_delta) is invertible in float64 "
                f"(cond <= {MAX_COND_GAMMA:.0e})",
                f"cond = {cond:.3g} for agent {i}'s channel of order {ch.order}",
            )


def interpolation_raw(ob: dict[str, Any]) -> str:
    return str(ob.get("interpolation", "cubic"))


def _output_noise(ctx: _Ctx, spec: dict[str, Any]) -> OutputNoise:
    kind = spec.get("kind")
    if kind == "none":
        return OutputNoise()
    if kind != "uniform":
        raise ctx.fail("noise.output.kind", "'uniform' or 'none'", _describe(kind))
    _only(ctx, "noise.output", spec, ("kind", "bound"))
    b = float(spec.get("bound", math.nan))
    if not b >= 0:
        raise ctx.fail("noise.output.bound", "a number >= 0", spec.get("bound", "nothing"))
    return OutputNoise(b)


def _process_noise(ctx: _Ctx, spec: dict[str, Any]) -> ProcessNoise:
    kind = spec.get("kind")
    if kind == "none":
        return ProcessNoise()
    if kind == "sine":
        _only(ctx, "noise.process", spec, ("kind", "amplitude", "omega"))
        for k in ("amplitude", "omega"):
            if k not in spec:
                raise ctx.fail(f"noise.process.{k}", "this key for kind 'sine'", "nothing")
        return ProcessNoise(
            "sine", amplitude=float(spec["amplitude"]), frequency=float(spec["omega"])
        )
    if kind == "uniform":
        _only(ctx, "noise.process", spec, ("kind", "bound"))
        b = float(spec.get("bound", math.nan))
        if not b >= 0:
            raise ctx.fail("noise.process.bound", "a number >= 0", spec.get("bound", "nothing"))
        return ProcessNoise("uniform", bound=b)
    raise ctx.fail("noise.process.kind", "'sine', 'uniform' or 'none'", _describe(kind))


def _only(ctx: _Ctx, fld: str, spec: dict[str, Any], allowed: tuple[str, ...]) -> None:
    for k in spec:
        if k not in allowed:
            raise ctx.fail(f"{fld}.{k}", f"only {', '.join(allowed)} here", k)


def warn(lines: list[str]) -> None:
    for line in lines:
        print(f"fdo: warning: {line}", file=sys.stderr)
