"""The clock an agent runs under: virtual (sample time) or the wall clock with its tolerances.

One type for both engines and the agent process: the command line's ``--clock virtual|wall``
becomes a :class:`Clock` where it is read (:meth:`Clock.parse`), and nothing past that edge
speaks of clocks by name.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["DEADLINE", "GRACE", "VIRTUAL", "Clock", "WallPolicy"]

#: Wall clock: how long after its sample time a step waits for blocks still due (s).
GRACE = 0.001
#: Wall clock: a step processed later than this after its sample time is a deadline miss (s).
DEADLINE = 0.002

#: The names the command line gives the clocks.
NAMES = ("virtual", "wall")


@dataclass(frozen=True)
class WallPolicy:
    """The wall clock's two tolerances (seconds after a sample's time)."""

    grace: float = GRACE
    deadline: float = DEADLINE


@dataclass(frozen=True)
class Clock:
    """Virtual time (``policy`` is ``None``) or the wall clock under ``policy``.

    Virtual time: a step runs once everything due by its sample is in, however long that
    takes. Wall clock: sample ``k`` belongs to wall time ``t0 + k dt`` (:mod:`fdo.engine.driver`).
    """

    policy: WallPolicy | None = None

    @classmethod
    def virtual(cls) -> Clock:
        """Sample time: what ``fdo simulate`` runs."""
        return VIRTUAL

    @classmethod
    def wall(cls, policy: WallPolicy | None = None) -> Clock:
        """The wall clock, under ``policy`` (the default tolerances when ``None``)."""
        return cls(policy if policy is not None else WallPolicy())

    @classmethod
    def parse(cls, name: str) -> Clock:
        """The clock the command line names (``"virtual"`` or ``"wall"``).

        Raises
        ------
        ValueError
            If ``name`` is neither.
        """
        if name == "virtual":
            return VIRTUAL
        if name == "wall":
            return cls.wall()
        raise ValueError(f"--clock: expected one of {', '.join(NAMES)}, found {name!r}")

    @property
    def is_wall(self) -> bool:
        """Whether this is the wall clock."""
        return self.policy is not None

    @property
    def name(self) -> str:
        """The command line's name of this clock."""
        return "wall" if self.policy is not None else "virtual"


#: Virtual time (a :class:`Clock` holds no state: one is enough).
VIRTUAL = Clock()
