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


def wire_round_trip(msg):
    """Serialise and deserialise a message: proves every field holds a publishable value."""
    from rclpy.serialization import deserialize_message, serialize_message

    return deserialize_message(serialize_message(msg), type(msg))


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


# --------------------------------------------------------------------------------------------
# Planner node harness (shared by the node tests)
# --------------------------------------------------------------------------------------------

class NodeHarness:
    """A planner node and a client node spinning in one executor thread (in-process).

    ``paths`` collects ``plan`` messages (latched QoS), ``answers`` the planner's per-goal
    /diagnostics key/values (dicts with ``goal_stamp``, ``goal_code``, ...). Close with
    :meth:`close` (executor shutdown, join, destroy nodes, context shutdown: the order that
    avoids spurious shutdown exceptions).
    """

    def __init__(self, parameters=None, *, num_threads=4, wait_for_goal_sub=True, namespace=""):
        import threading
        import time

        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseStamped
        from nav_msgs.msg import Path
        from rclpy.executors import MultiThreadedExecutor
        from rclpy.parameter import Parameter
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

        from foci_ros.ros.planner_node import PlannerNode
        from foci_ros.ros.process import Spinner

        # the built-in scene's default start stands in for a robot (as in the demo); a loaded
        # machine must not turn a plan into TIMEOUT in tests that are not about the budget
        params = {"localization.enabled": False, "node.use_scene_start": True, "planning.time_budget": 30.0}
        params.update(parameters or {})
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=ros_domain_id())
        self.executor = None
        self.node = None
        self.client = None
        try:
            self.node = PlannerNode(context=self.ctx, namespace=namespace, parameter_overrides=[
                Parameter(k, value=v) for k, v in params.items()])
            self.client = rclpy.create_node("test_client", context=self.ctx, namespace=namespace)
        except BaseException:
            self.ctx.try_shutdown()
            raise
        self.paths = []
        self.answers = []
        self.cv = threading.Condition()
        self.latched = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                                  durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.client.create_subscription(Path, "plan", self._on_path, self.latched)
        self.client.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, 50)
        self.goal_pub = self.client.create_publisher(
            PoseStamped, "goal_pose", QoSProfile(depth=5, reliability=ReliabilityPolicy.RELIABLE))
        self.executor = MultiThreadedExecutor(num_threads=num_threads, context=self.ctx)
        self.executor.add_node(self.node)
        self.executor.add_node(self.client)
        self.spinner = Spinner(self.executor, name="test-harness", label="test harness").start()
        deadline = time.time() + 10
        while (wait_for_goal_sub and self.goal_pub.get_subscription_count() == 0
               and time.time() < deadline):
            time.sleep(0.05)

    def _on_path(self, msg):
        with self.cv:
            self.paths.append(msg)
            self.cv.notify_all()

    def _on_diag(self, msg):
        import time
        with self.cv:
            for s in msg.status:
                kv = {v.key: v.value for v in s.values}
                if "goal_stamp" in kv:
                    kv["_received"] = time.monotonic()
                    self.answers.append(kv)
            self.cv.notify_all()

    def send(self, x, y, yaw, frame="map", z=0.0):
        """Publish a goal; returns its stamp key as the node echoes it ("sec.nanosec")."""
        from foci_ros.ros.conversions import make_pose_stamped, stamp_key
        msg = make_pose_stamped(x, y, z, yaw, frame, self.client.get_clock().now().to_msg())
        self.goal_pub.publish(msg)
        return stamp_key(msg.header.stamp)

    def publish_goal(self, msg):
        """Publish a prepared PoseStamped (stamped now); returns its stamp key."""
        from foci_ros.ros.conversions import stamp_key
        msg.header.stamp = self.client.get_clock().now().to_msg()
        self.goal_pub.publish(msg)
        return stamp_key(msg.header.stamp)

    def wait_paths(self, n, timeout=60.0, nonempty=False):
        """The received paths once ``n`` (non-empty ones with ``nonempty``) are in, or at timeout."""
        def have():
            return len([p for p in self.paths if p.poses or not nonempty]) >= n
        with self.cv:
            self.cv.wait_for(have, timeout)
            return [p for p in self.paths if p.poses or not nonempty]

    def wait_answer(self, stamp, timeout=60.0):
        """The /diagnostics answer dict whose goal_stamp is ``stamp`` (None after ``timeout``)."""
        def find():
            return next((a for a in self.answers if a.get("goal_stamp") == stamp), None)
        with self.cv:
            self.cv.wait_for(lambda: find() is not None, timeout)
            return find()

    def record_publishes(self):
        """Context manager: a list that collects ``(topic name, message)`` of everything the
        node publishes through its guarded publish, in the order and on the thread it does it
        (exact, unlike the order in which a client's callbacks of two topics run)."""
        import contextlib

        @contextlib.contextmanager
        def recording():
            rec = []
            real = self.node._publish

            def wrapped(pub, msg):
                ok = real(pub, msg)
                with self.cv:
                    rec.append((pub.topic_name.rsplit("/", 1)[-1], msg))
                    self.cv.notify_all()
                return ok
            self.node._publish = wrapped
            try:
                yield rec
            finally:
                del self.node._publish  # the class's method again
        return recording()

    def wait_until(self, predicate, timeout=10.0, step=0.05):
        """Poll ``predicate()`` until true; returns its last value."""
        import time
        deadline = time.time() + timeout
        value = predicate()
        while not value and time.time() < deadline:
            time.sleep(step)
            value = predicate()
        return value

    def close(self):
        from foci_ros.ros.process import drain_executor

        if self.executor is not None:  # no callback may outlive its node (see Spinner)
            self.spinner.close(10.0)
        for n in (self.node, self.client):
            if n is not None:
                n.destroy_node()
        if self.executor is not None:
            drain_executor(self.executor, 0.0)
        self.ctx.try_shutdown()
        import gc
        gc.collect()  # whatever rclpy prints of this harness's tasks lands in this test's output


@pytest.fixture(scope="module")
def node_harness():
    """A module-wide :class:`NodeHarness` on the corridor scene, localization off."""
    h = NodeHarness()
    yield h
    h.close()
