"""Shared pytest setup: keep every rclpy participant on this machine, in a private domain.

This runs before any test module imports rclpy or a message package, so the settings apply to
the test process and to every node a test starts as a subprocess (they inherit os.environ).
"""

import os
import tempfile

# Network safety (non-negotiable): Fast DDS must not multicast on the network interface.
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
# Static peers are contacted despite LOCALHOST, and a DDS profile file could re-enable
# multicast: the tests run without either.
for _name in ('ROS_STATIC_PEERS', 'ROS_LOCALHOST_ONLY', 'FASTRTPS_DEFAULT_PROFILES_FILE',
              'FASTDDS_DEFAULT_PROFILES_FILE', 'RMW_FASTRTPS_USE_QOS_FROM_XML'):
    os.environ.pop(_name, None)
os.environ.setdefault('ROS_DOMAIN_ID', '77')
if not os.environ.get('ROS_LOG_DIR'):
    os.environ['ROS_LOG_DIR'] = tempfile.mkdtemp(prefix='foci_ros_test_log_')
# Type-check message field assignments: without this an int or numpy.float32 in a float64 field
# serialises as garbage instead of failing (read at message-module import, hence here).
os.environ.setdefault('ROS_PYTHON_CHECK_FIELDS', '1')

import pytest  # noqa: E402


def ros_domain_id() -> int:
    """The private DDS domain of this test run (ROS_DOMAIN_ID, default 77)."""
    return int(os.environ['ROS_DOMAIN_ID'])


@pytest.fixture
def ros_context():
    """A fresh, initialised ``rclpy.Context`` on the private domain; shut down afterwards.

    Pass ``context=ros_context`` to every Node and Executor. Tear down executors and nodes
    before the fixture finishes (executor.shutdown, join the spin thread, destroy nodes).
    """
    import rclpy

    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=ros_domain_id())
    try:
        yield ctx
    finally:
        ctx.try_shutdown()


@pytest.fixture(scope='session')
def builtin_scene():
    """``builtin_scene(name, seed=0)`` -> the built-in scene, built once per test session.

    Treat the result as read-only: it is shared by every test that asks for the same scene.
    """
    import functools

    from foci_ros import scenes

    return functools.lru_cache(maxsize=None)(lambda name, seed=0: scenes.build(name, seed=seed))
