"""Exceptions raised by retempo.

Every error caused by bad input is a :class:`RetempoError`, itself a
:class:`ValueError`, so ``except ValueError`` keeps working for callers that do
not know retempo.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator, Mapping
from typing import Any

__all__ = ["InfeasibleError", "Problem", "RetempoError", "RetempoWarning"]


class RetempoError(ValueError):
    """Invalid input: the message names the argument, file, line, joint or beat.

    The same facts are attributes, for programs that handle the error: ``arg``
    (the argument, such as ``"tau"`` or ``"skeleton"``), ``index`` (the first
    offending element or row), ``file`` and ``line`` (1-based); each is None
    where it does not apply or is unknown.
    """

    def __init__(
        self,
        message: str = "",
        *,
        arg: str | None = None,
        index: int | None = None,
        file: str | None = None,
        line: int | None = None,
    ) -> None:
        super().__init__(message)
        self.arg = arg
        self.index = index
        self.file = file
        self.line = line


@dataclasses.dataclass(frozen=True)
class Problem(Mapping[str, Any]):
    """One segment and joint whose output breaks a limit, at its worst point.

    A typed record that also reads as a mapping (``p["joint"]``, ``dict(p)``),
    as the plain dicts it replaces did.
    """

    segment: int
    """Index of the beat segment."""
    beats: tuple[float, float]
    """The segment's beat range."""
    joint: str
    kind: str
    """``"position"``, ``"velocity"`` or ``"acceleration"``."""
    time: float
    """Output time of the worst point [s]."""
    beat: float
    """Beat of the worst point."""
    value: float
    """The position [rad], velocity [rad/s] or acceleration [rad/s²] there."""
    estimate: float
    """``value`` with the bound on its overshoot before the next check point."""
    limit: float
    """The bound broken, in the unit of ``value``."""
    in_blend: bool
    """Whether the point lies in a blend between segments."""

    def __getitem__(self, key: str) -> Any:
        if key not in _PROBLEM_FIELDS:
            raise KeyError(key)
        return getattr(self, key)

    def __iter__(self) -> Iterator[str]:
        return iter(_PROBLEM_FIELDS)

    def __len__(self) -> int:
        return len(_PROBLEM_FIELDS)


_PROBLEM_FIELDS = tuple(f.name for f in dataclasses.fields(Problem))


class InfeasibleError(RetempoError):
    """No weighting of the layers meets the limits (Sec. III-B).

    ``problems`` lists one :class:`Problem` per (segment, joint): which limit
    the output breaks, where, by how much. ``result`` is the best-effort
    :class:`retempo.ScaleResult`, if one was made.
    """

    def __init__(
        self, message: str, problems: list[Problem] | None = None, result: Any = None
    ) -> None:
        super().__init__(message)
        self.problems = problems or []
        self.result = result


class RetempoWarning(UserWarning):
    """Something was assumed or left out on the caller's behalf; the message
    says what (for example an assumed frame rate, or motion after the last beat)."""
