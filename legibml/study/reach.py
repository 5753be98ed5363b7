"""What a robot saw of one reach (or walk): its commitments and the changes of its most likely goal."""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class Reach:
    """What the robot saw of one reach.

    Attributes:
        goal: The goal reached for.
        duration: The reach's duration, seconds.
        commitments: ``(t, goal)`` each time the belief committed to a goal (or switched), seconds from the
            reach's start.
        changes: How often the most likely goal changed (a mobile robot's replans).
    """

    goal: str
    duration: float
    commitments: tuple[tuple[float, str], ...]
    changes: int

    @property
    def first_correct(self) -> float | None:
        """Seconds until the first commitment to the true goal, or ``None``."""
        return next((t for t, g in self.commitments if g == self.goal), None)

    @property
    def time_to_correct(self) -> float:
        """:attr:`first_correct`, or the whole reach's duration without one."""
        first = self.first_correct
        return self.duration if first is None else first

    @property
    def fraction_at_correct(self) -> float:
        """:attr:`time_to_correct` as a fraction of the reach's duration."""
        return self.time_to_correct / self.duration if self.duration > 0 else 1.0

    @property
    def wrong_first(self) -> bool:
        """Whether the first commitment was to another goal."""
        return bool(self.commitments) and self.commitments[0][1] != self.goal

    @property
    def wrong_commitments(self) -> int:
        """Commitments to another goal than the true one."""
        return sum(g != self.goal for _, g in self.commitments)


@dataclass
class ReachRecorder:
    """Collects a reach's beliefs as they come (:meth:`belief`) into a :class:`Reach` (:meth:`close`).

    The reach starts at its first belief that is reaching; a belief before it is not counted.

    Attributes:
        start: Time of the reach's first belief, seconds (``None`` before it).
        last: Time of its latest.
        replans: Replans reported by the robot itself (counted by the caller), used by ``close(robot=True)``.
    """

    start: float | None = None
    last: float | None = None
    replans: int = 0
    _committed: str | None = None
    _most_likely: str | None = None
    _commitments: list[tuple[float, str]] = field(default_factory=list)
    _changes: int = 0

    def belief(self, t: float, committed: str | None, most_likely: str | None, reaching: bool = True) -> None:
        """One belief: its time (seconds), committed and most likely goals, and whether a reach is under way."""
        if self.start is None:
            if not reaching:
                return
            self.start = t
        self.last = t
        if committed is not None and committed != self._committed:
            self._commitments.append((t - self.start, committed))
        self._committed = committed
        if self._most_likely is not None and most_likely != self._most_likely:
            self._changes += 1
        self._most_likely = most_likely

    @property
    def most_likely(self) -> str | None:
        """The latest belief's most likely goal."""
        return self._most_likely

    def close(self, goal: str, end: float | None = None, robot: bool = False) -> Reach | None:
        """The reach, now that ``goal`` is known to be its goal (``None`` if it never moved).

        Args:
            goal: Its true goal.
            end: When it ended, seconds (default: its latest belief).
            robot: Count the robot's own :attr:`replans` rather than the most likely goal's changes.
        """
        end = self.last if end is None else end
        if self.start is None or end is None or end <= self.start:
            return None
        return Reach(goal, end - self.start, tuple(self._commitments), self.replans if robot else self._changes)
