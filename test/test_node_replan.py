"""Replanning in the node (receding horizon): odometry moves the robot along the published plan; the node
replans at planning.replan_rate, every published replan is collision-free and continuous with the
trajectory it replaces, and a replan that fails the check is not published."""
import math
import threading
import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry

from conftest import NodeHarness
from foci_ros.check import ClearanceChecker, densify
from foci_ros.ros.conversions import make_odometry, time_to_seconds
from test_node import path_array


def stamped(msg):
    """(P, 5) [t, x, y, z, yaw] of a Path with absolute pose stamps (node clock, seconds)."""
    arr = path_array(msg)
    t = np.array([time_to_seconds(p.header.stamp) for p in msg.poses])
    return np.c_[t, arr]


def interpolate(track, t):
    """Pose (4,) and map-frame velocity (4,) of a stamped track at time t (clamped at the ends)."""
    ts = track[:, 0]
    if t <= ts[0]:
        return track[0, 1:].copy(), np.zeros(4)
    if t >= ts[-1]:
        return track[-1, 1:].copy(), np.zeros(4)
    i = int(np.searchsorted(ts, t)) - 1
    a = (t - ts[i]) / (ts[i + 1] - ts[i])
    p0, p1 = track[i, 1:], track[i + 1, 1:]
    d = p1 - p0
    d[3] = math.remainder(d[3], 2 * math.pi)
    return p0 + a * d, d / (ts[i + 1] - ts[i])


class WalkHarness(NodeHarness):
    """The robot follows the newest non-empty plan perfectly; its odometry (odom = map, the node
    takes odometry as map-frame) goes out at 50 Hz."""

    def __init__(self, parameters):
        super().__init__(parameters)
        self.odom_pub = self.client.create_publisher(Odometry, "odom", 50)
        self.diags = []
        self.client.create_subscription(DiagnosticArray, "/diagnostics", self._on_replan_diag, 50)
        self.track = None
        self.start = np.asarray(self.node.builtin.start, dtype=np.float64)
        # what the node publishes, in the order its worker thread does it: ("plan", end xy) and
        # ("diag", key/values); tests judge the order here, where it is exact (the client's
        # callbacks of two topics may run in either order)
        self.events = []
        real_plan, real_diag = self.node._publish_plan, self.node._publish_diagnostics

        def plan(result, planner, t_start=None):
            with self.cv:
                self.events.append(("plan", np.asarray(result.poses[-1, 1:3], dtype=float)))
                self.cv.notify_all()
            return real_plan(result, planner, t_start)

        def diag(extra=None):
            if extra and "replans_rejected" in extra:
                with self.cv:
                    self.events.append(("diag", dict(extra)))
                    self.cv.notify_all()
            real_diag(extra)

        self.node._publish_plan, self.node._publish_diagnostics = plan, diag
        self._stop = threading.Event()
        self._odom_thread = threading.Thread(target=self._odometry, daemon=True)
        self._odom_thread.start()

    def _on_replan_diag(self, msg):
        for s in msg.status:
            kv = {v.key: v.value for v in s.values}
            if "replans_published" in kv:
                self.diags.append(kv)

    def wait_events(self, predicate, timeout):
        """Wait until ``predicate(events)`` is true; returns its last value."""
        with self.cv:
            self.cv.wait_for(lambda: predicate(self.events), timeout)
            return predicate(self.events)

    def wait_odometry(self, timeout=60.0):
        """Until the node has the robot's state from the walk's odometry."""
        def have():
            try:
                self.node.start_state()
                return True
            except Exception:  # noqa: BLE001 - NoStateError until odometry arrives
                return False
        assert self.wait_until(have, timeout), "no odometry reached the node"

    def now(self):
        return self.client.get_clock().now().nanoseconds * 1e-9

    def _odometry(self):
        while not self._stop.is_set():
            with self.cv:
                nonempty = [p for p in self.paths if p.poses]
                if nonempty:
                    self.track = stamped(nonempty[-1])
            stamp = self.client.get_clock().now()     # the pose's own time (as test_node_live)
            t = stamp.nanoseconds * 1e-9
            if self.track is None:
                pose, vel = self.start.copy(), np.zeros(4)
            else:
                pose, vel = interpolate(self.track, t)
            c, s = math.cos(pose[3]), math.sin(pose[3])
            twist = [c * vel[0] + s * vel[1], -s * vel[0] + c * vel[1], 0.0, 0.0, 0.0, vel[3]]
            msg = make_odometry(*[float(v) for v in pose], None, "odom", stamp.to_msg(), "base", twist=twist)
            try:
                self.odom_pub.publish(msg)
            except Exception:  # noqa: BLE001 - shutting down
                return
            time.sleep(0.02)

    def close(self):
        self._stop.set()
        self._odom_thread.join(timeout=5)
        super().close()


@pytest.fixture
def walk():
    # a replan budget no loaded machine runs over: these tests are not about time
    h = WalkHarness({"planning.replan_rate": 10.0, "node.start_source": "odometry",
                     "planning.replan_time_budget": 5.0})
    yield h
    h.close()


#: through the doorway to the far corner: several seconds of walking, so several replans
FAR = np.array([2.5, 1.5, 0.0])


@pytest.mark.slow
def test_replans_follow_the_walk_and_stay_continuous(walk):
    node = walk.node
    walk.wait_odometry()
    walk.send(*FAR)
    assert walk.wait_events(lambda ev: len(_plans(ev)) >= 5, 180.0), "not 1 plan + 4 replans"
    paths = walk.wait_paths(5, timeout=60.0, nonempty=True)
    assert len(paths) >= 5
    checker = ClearanceChecker(node.planner.scene, node.planner.robot, sigma_extent=2.0, min_opacity=0.1)
    tracks = [stamped(p) for p in paths]
    for prev, new in zip(tracks, tracks[1:]):
        assert checker.check(densify(new[:, 1:], 0.02)).collision_free
        # continuity at the switch: the new path starts where the one it replaces is at that time
        ref, _ = interpolate(prev, new[0, 0])
        assert np.linalg.norm(new[0, 1:3] - ref[:2]) < 0.01 + 1e-3, (new[0], ref)
        assert abs(math.remainder(new[0, 4] - ref[3], 2 * math.pi)) < 0.02
        assert new[0, 0] > prev[0, 0]  # each starts later than the one before
        # the same goal, reached at rest
        assert np.linalg.norm(new[-1, 1:3] - FAR[:2]) < 0.05
    assert walk.wait_until(lambda: walk.diags and int(walk.diags[-1]["replans_published"]) >= 4, 30.0)


def _plans(events):
    return [e[1] for e in events if e[0] == "plan"]


@pytest.mark.slow
def test_replan_failing_the_check_is_not_published(walk):
    node = walk.node
    walk.wait_odometry()
    walk.send(*FAR)
    assert walk.wait_events(lambda ev: len(_plans(ev)) >= 3, 120.0), "no plan and two replans"
    # from now on every candidate fails the independent check (a clearance no path can have)
    node.planner.checker.min_clearance = 100.0

    def by_check(e):
        last = e[1]["replan_last"] if e[0] == "diag" else ""
        return last.startswith("kept the current trajectory") and "clearance" in last and "budget" not in last

    def rejections(ev):  # the worker's events from its first rejection by the check on
        first = next((i for i, e in enumerate(ev) if by_check(e)), None)
        return None if first is None else ev[first:]

    def done(ev):  # two more rejections, or the loop ended (the robot reached the goal)
        r = rejections(ev)
        return r is not None and (int(r[-1][1]["replans_rejected"]) >= int(r[0][1]["replans_rejected"]) + 2
                                  or r[-1][1].get("replan_goal_reached") in (True, "True"))

    assert walk.wait_events(done, 120.0), walk.events[-3:]
    # a replan already past its check when the clearance changed may come out before the first
    # rejection; after it, nothing is published
    assert not _plans(rejections(walk.events))


@pytest.mark.slow
def test_newer_goal_preempts_the_replanning(walk):
    built = walk.node.builtin
    walk.wait_odometry()
    key = walk.send(*built.goal[:2], built.goal[3])
    assert walk.wait_events(lambda ev: len(_plans(ev)) >= 3, 120.0), "no plan and two replans"
    other = np.array([2.5, -1.5])  # through the same doorway, another corner: from a moving robot
    key2 = walk.send(*other, 0.0)
    answer = walk.wait_answer(key2, 120.0)
    assert answer is not None and answer["goal_code"] == "NONE", answer

    def to_other(ev):
        return [np.linalg.norm(p - other) < 0.05 for p in _plans(ev)]
    # the plan for the newer goal and two of its replans
    assert walk.wait_events(lambda ev: sum(to_other(ev)) >= 3, 120.0), walk.diags[-1:]
    flags = to_other(walk.events)
    first_new = flags.index(True)
    # after the preemption every published path (the plan and its replans) goes to the new goal
    assert all(flags[first_new:]), flags
    assert walk.wait_answer(key, 1.0)["goal_code"] == "NONE"  # the first goal's answer stays
