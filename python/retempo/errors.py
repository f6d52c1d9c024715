"""Exceptions raised by retempo.

Every error caused by bad input is a :class:`RetempoError`, itself a
:class:`ValueError`, so ``except ValueError`` keeps working for callers that do
not know retempo.
"""

from __future__ import annotations

__all__ = ["InfeasibleError", "RetempoError", "RetempoWarning"]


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


class InfeasibleError(RetempoError):
    """No weighting of the layers meets the limits (Sec. III-B).

    ``problems`` lists one dict per (segment, joint) with keys ``segment``,
    ``beats`` (the segment's beat range), ``joint``, ``kind`` (``"position"``,
    ``"velocity"`` or ``"acceleration"``), ``time`` [s], ``value`` and ``limit``.
    ``result`` is the best-effort :class:`retempo.ScaleResult`, if one was made.
    """

    def __init__(self, message: str, problems: list[dict] | None = None, result=None) -> None:
        super().__init__(message)
        self.problems = problems or []
        self.result = result


class RetempoWarning(UserWarning):
    """Something was assumed or left out on the caller's behalf; the message
    says what (for example an assumed frame rate, or motion after the last beat)."""
