"""The estimation methods fdo can run, by name (all share the engines and the network).

The method modules are imported on demand: a node process pays for the one it runs only
(scipy.signal, which the baselines' pole placement needs, costs a second to import).
"""

from __future__ import annotations

from fdo.agent.core import Method, SystemSpec
from fdo.topology import Plan

__all__ = [
    "METHODS",
    "check_method",
    "make_method",
]

METHODS = ("kernel", "luenberger", "finite-time")


def check_method(name: str, field: str = "--method") -> str:
    """``name`` if it is one of :data:`METHODS`.

    Parameters
    ----------
    name : the method name as given (a command-line value or a list entry).
    field : the option or field it came from, named in the error.

    Returns
    -------
    The name, unchanged.

    Raises
    ------
    ValueError
        ``"<field>: expected one of ..., found '<name>'"``, which
        ``fdo.config.design.checked_method`` turns into the shell's one-line
        :class:`~fdo.errors.InputError`.
    """
    if name not in METHODS:
        raise ValueError(f"{field}: expected one of {', '.join(METHODS)}, found {name!r}")
    return name


def make_method(name: str, spec: SystemSpec, plan: Plan) -> Method:
    """The method called ``name`` for this system and plan.

    Its module is imported here, on demand (see the module docstring).

    Parameters
    ----------
    name : one of :data:`METHODS`.
    spec : the system the cores run on.
    plan : the offline design.

    Returns
    -------
    The :class:`~fdo.agent.core.Method`.

    Raises
    ------
    ValueError
        If ``name`` is not in :data:`METHODS` (:func:`check_method`).
    """

    check_method(name)
    if name == "kernel":
        from fdo.agent.fixed_time import KernelMethod

        return KernelMethod(spec, plan)
    if name == "luenberger":
        from fdo.agent.baselines.luenberger import LuenbergerMethod

        return LuenbergerMethod(spec, plan)
    if name == "finite-time":
        from fdo.agent.baselines.finite_time import FiniteTimeMethod

        return FiniteTimeMethod(spec, plan)
    raise AssertionError(f"{name!r} is in METHODS but has no constructor here")
