"""``diagnostic_msgs/DiagnosticArray`` of the planner node (its per-goal answers and status)."""

from __future__ import annotations

from typing import Any, Mapping, Optional, Union

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

from .conversions import ConversionError, StampLike, make_header

__all__ = ['make_diagnostic_array']

_LEVELS = {0: 'OK', 1: 'WARN', 2: 'ERROR', 3: 'STALE'}


def _level_byte(level: Union[int, bytes]) -> bytes:
    if isinstance(level, (bytes, bytearray)):
        if len(level) != 1:
            raise ConversionError(f'diagnostic level must be one byte, got {level!r}')
        value = level[0]
    else:
        try:
            value = int(level)
        except (TypeError, ValueError):
            raise ConversionError(f'diagnostic level must be 0..3, got {level!r}') from None
    if value not in _LEVELS:
        raise ConversionError(f'diagnostic level must be 0 (OK), 1 (WARN), 2 (ERROR) or '
                              f'3 (STALE), got {value}')
    return bytes([value])


def _format_value(value: Any) -> str:
    if isinstance(value, (bool, np.bool_)):
        return 'true' if value else 'false'
    if isinstance(value, (float, np.floating)):
        return format(float(value), '.9g')
    return str(value)


def make_diagnostic_array(name: str, level: Union[int, bytes], message: str,
                          key_values: Optional[Mapping[str, Any]], stamp: StampLike, *,
                          hardware_id: str = '') -> DiagnosticArray:
    """A DiagnosticArray with one DiagnosticStatus.

    ``level`` is 0 OK, 1 WARN, 2 ERROR, 3 STALE (int or the message's one-byte constants);
    ``key_values`` values are formatted as text (floats with 9 significant digits, bools as
    true/false), in the mapping's order.
    """
    status = DiagnosticStatus()
    status.level = _level_byte(level)
    status.name = str(name)
    status.message = str(message)
    status.hardware_id = str(hardware_id)
    status.values = [KeyValue(key=str(k), value=_format_value(v))
                     for k, v in (key_values or {}).items()]
    arr = DiagnosticArray()
    arr.header = make_header('', stamp)
    arr.status = [status]
    return arr


