"""Tests of foci_ros.ros.diagnostics: the DiagnosticArray builder."""

import pytest
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus

from conftest import wire_round_trip
from foci_ros.ros.conversions import ConversionError
from foci_ros.ros.diagnostics import make_diagnostic_array


def test_diagnostic_array():
    arr = make_diagnostic_array('foci_planner', 1, 'slow solve',
                                     {'solve_time_s': 0.123456789012, 'ok': True, 'n': 3},
                                     Time(sec=9))
    arr = wire_round_trip(arr)
    assert isinstance(arr, DiagnosticArray) and arr.header.stamp.sec == 9
    (status,) = arr.status
    assert status.level == DiagnosticStatus.WARN and status.name == 'foci_planner'
    assert status.message == 'slow solve'
    assert [(kv.key, kv.value) for kv in status.values] == [
        ('solve_time_s', '0.123456789'), ('ok', 'true'), ('n', '3')]
    assert make_diagnostic_array('x', DiagnosticStatus.ERROR, '', {}, Time()) \
        .status[0].level == DiagnosticStatus.ERROR
    with pytest.raises(ConversionError, match='level'):
        make_diagnostic_array('x', 7, '', {}, Time())
