"""Result codes: Nav2's ComputePathToPose numbers, one enum for the core and the node.

The core (planner, guess, replanning, the live world) and the node carry a :class:`ResultCode`;
text is made only where a result leaves the package: log lines and ``/diagnostics`` (the name,
``str(code)``), the action's ``error_code`` (``int(code)``), JSON records (``code.name``).
"""
from __future__ import annotations

from enum import IntEnum

__all__ = ["ResultCode"]


class ResultCode(IntEnum):
    """Why a plan ended (``nav2_msgs/action/ComputePathToPose`` result numbers)."""

    NONE = 0
    UNKNOWN = 200
    INVALID_PLANNER = 201
    TF_ERROR = 202
    START_OUTSIDE_MAP = 203
    GOAL_OUTSIDE_MAP = 204
    START_OCCUPIED = 205
    GOAL_OCCUPIED = 206
    TIMEOUT = 207
    NO_VALID_PATH = 208
    CANCELED = 209
    INVALID_INPUT = 210

    def __str__(self) -> str:            # text at the boundary: the name ("NO_VALID_PATH")
        return self.name

    def __format__(self, spec: str) -> str:
        return format(self.name, spec)

    @classmethod
    def parse(cls, value: "ResultCode | str | int") -> "ResultCode":
        """The code of a name (``"TIMEOUT"``) or a number (207); ValueError for anything else."""
        if isinstance(value, cls):
            return value
        if isinstance(value, str):
            try:
                return cls[value]
            except KeyError:
                raise ValueError(f"unknown result code {value!r}") from None
        return cls(int(value))
