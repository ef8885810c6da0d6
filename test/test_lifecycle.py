"""Lifecycle transitions from every state, and a bounded process shutdown.

In-process: every transition id from every primary state through the ``change_state`` service
(valid ones succeed, invalid ones are answered ``success = false`` and the node keeps serving).
Through the installed executable (what ``ros2 run`` starts): SIGINT / SIGTERM with
``use_sim_time`` and no ``/clock``, started the way a script's background job starts it (SIGINT
inherited *ignored*), idle and during a solve; the lifecycle *shutdown* transition ends the
process; an invalid transition on the running process does not crash it.
"""
import math
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import NodeHarness, ros_domain_id

ROOT = Path(__file__).resolve().parents[1]
EXE = ROOT / "install" / "lib" / "foci_ros" / "planner"
#: parameters that make one corridor solve take seconds (a solve to interrupt)
SLOW = {"trajectory.samples": 2000, "trajectory.control_points": 100}


def _wait(fut, timeout=60.0):
    deadline = time.time() + timeout
    while not fut.done() and time.time() < deadline:
        time.sleep(0.02)
    assert fut.done(), f"no answer within {timeout} s"
    return fut.result()


class _Lifecycle:
    """change_state / get_state clients of ``<ns>/planner`` on a client node."""

    def __init__(self, node, ns: str):
        from lifecycle_msgs.srv import ChangeState, GetState
        self._cs, self._gs = ChangeState, GetState
        self.change = node.create_client(ChangeState, f"{ns}/planner/change_state")
        self.get = node.create_client(GetState, f"{ns}/planner/get_state")
        assert self.change.wait_for_service(timeout_sec=60.0) and self.get.wait_for_service(timeout_sec=60.0)

    def state(self) -> int:
        return _wait(self.get.call_async(self._gs.Request()), 30.0).current_state.id

    def transition(self, tid: int) -> bool:
        from lifecycle_msgs.msg import Transition
        return _wait(self.change.call_async(self._cs.Request(transition=Transition(id=tid))), 120.0).success


def _transitions():
    from lifecycle_msgs.msg import State, Transition as T
    valid = {State.PRIMARY_STATE_UNCONFIGURED: {T.TRANSITION_CONFIGURE: State.PRIMARY_STATE_INACTIVE,
                                                T.TRANSITION_UNCONFIGURED_SHUTDOWN: None},
             State.PRIMARY_STATE_INACTIVE: {T.TRANSITION_CLEANUP: State.PRIMARY_STATE_UNCONFIGURED,
                                            T.TRANSITION_ACTIVATE: State.PRIMARY_STATE_ACTIVE,
                                            T.TRANSITION_INACTIVE_SHUTDOWN: None},
             State.PRIMARY_STATE_ACTIVE: {T.TRANSITION_DEACTIVATE: State.PRIMARY_STATE_INACTIVE,
                                          T.TRANSITION_ACTIVE_SHUTDOWN: None}}
    # the seven a client may request, plus ids of the internal ones (on_configure_success, ...)
    ids = [T.TRANSITION_CONFIGURE, T.TRANSITION_CLEANUP, T.TRANSITION_ACTIVATE, T.TRANSITION_DEACTIVATE,
           T.TRANSITION_UNCONFIGURED_SHUTDOWN, T.TRANSITION_INACTIVE_SHUTDOWN, T.TRANSITION_ACTIVE_SHUTDOWN,
           T.TRANSITION_ON_CONFIGURE_SUCCESS, T.TRANSITION_ON_ERROR_FAILURE, 99]
    return valid, ids


@pytest.mark.slow
def test_every_transition_from_every_state():
    """Invalid transitions are answered false and change nothing; valid ones do what they say."""
    from lifecycle_msgs.msg import State, Transition as T
    valid, ids = _transitions()
    lc = NodeHarness({"node.autostart": False}, wait_for_goal_sub=False, namespace="/lc_matrix")
    try:
        svc = _Lifecycle(lc.client, "/lc_matrix")
        to = {State.PRIMARY_STATE_UNCONFIGURED: [],
              State.PRIMARY_STATE_INACTIVE: [T.TRANSITION_CONFIGURE],
              State.PRIMARY_STATE_ACTIVE: [T.TRANSITION_CONFIGURE, T.TRANSITION_ACTIVATE]}
        back = {State.PRIMARY_STATE_INACTIVE: {State.PRIMARY_STATE_UNCONFIGURED: [T.TRANSITION_CONFIGURE],
                                               State.PRIMARY_STATE_ACTIVE: [T.TRANSITION_DEACTIVATE]},
                State.PRIMARY_STATE_UNCONFIGURED: {State.PRIMARY_STATE_INACTIVE: [T.TRANSITION_CLEANUP]},
                State.PRIMARY_STATE_ACTIVE: {State.PRIMARY_STATE_INACTIVE: [T.TRANSITION_ACTIVATE]}}
        for state, path in to.items():
            for tid in path:
                assert svc.transition(tid)
            assert svc.state() == state
            for tid in ids:
                target = valid[state].get(tid, "invalid")
                if target is None:      # a shutdown: tested on nodes of their own below
                    continue
                ok = svc.transition(tid)
                if target == "invalid":
                    assert not ok, (state, tid)
                    assert svc.state() == state, (state, tid)
                else:
                    assert ok, (state, tid)
                    assert svc.state() == target, (state, tid)
                    for back_tid in back[state][target]:
                        assert svc.transition(back_tid)
                    assert svc.state() == state
            while svc.state() != State.PRIMARY_STATE_UNCONFIGURED:  # back to the start
                assert svc.transition({State.PRIMARY_STATE_ACTIVE: T.TRANSITION_DEACTIVATE,
                                       State.PRIMARY_STATE_INACTIVE: T.TRANSITION_CLEANUP}[svc.state()])
        # still serving after all of it
        assert svc.transition(T.TRANSITION_CONFIGURE) and svc.transition(T.TRANSITION_ACTIVATE)
        assert lc.wait_until(lambda: lc.goal_pub.get_subscription_count() > 0)
        key = lc.send(1.5, 0.0, math.pi / 2)
        assert lc.wait_answer(key, 120.0)["goal_code"] == "NONE"
    finally:
        lc.close()


@pytest.mark.slow
@pytest.mark.parametrize("state", ["unconfigured", "inactive", "active"])
def test_shutdown_transition_from_each_state(state):
    from lifecycle_msgs.msg import State, Transition as T
    ns = f"/lc_shutdown_{state}"
    finalized = []
    lc = NodeHarness({"node.autostart": False}, wait_for_goal_sub=False, namespace=ns)
    lc.node._on_finalized = lambda: finalized.append(True)
    try:
        svc = _Lifecycle(lc.client, ns)
        steps = {"unconfigured": [], "inactive": [T.TRANSITION_CONFIGURE],
                 "active": [T.TRANSITION_CONFIGURE, T.TRANSITION_ACTIVATE]}[state]
        for tid in steps:
            assert svc.transition(tid)
        shutdown = {"unconfigured": T.TRANSITION_UNCONFIGURED_SHUTDOWN, "inactive": T.TRANSITION_INACTIVE_SHUTDOWN,
                    "active": T.TRANSITION_ACTIVE_SHUTDOWN}[state]
        assert svc.transition(shutdown)
        assert svc.state() == State.PRIMARY_STATE_FINALIZED
        assert finalized == [True] and lc.node.planner is None
        assert not svc.transition(T.TRANSITION_CONFIGURE)  # finalized: nothing more, no crash
    finally:
        lc.close()


# ---------------------------------------------------------------------------- the process

def _start(tmp_path, ns: str, extra: dict | None = None) -> tuple[subprocess.Popen, Path]:
    """The installed planner in ``ns`` with sim time and no /clock, SIGINT inherited ignored."""
    assert EXE.exists(), "make test builds install/ first"
    params = {"localization.enabled": "false", "node.use_scene_start": "true", "use_sim_time": "true",
              **(extra or {})}
    args = [str(EXE), "--ros-args", "-r", f"__ns:={ns}"]
    args += [a for k, v in params.items() for a in ("-p", f"{k}:={v}")]
    log = tmp_path / "planner.log"

    def ignore_sigint():  # what a non-interactive shell does to a background job
        signal.signal(signal.SIGINT, signal.SIG_IGN)

    with open(log, "w") as out:
        proc = subprocess.Popen(args, stdout=out, stderr=subprocess.STDOUT, preexec_fn=ignore_sigint)
    return proc, log


def _end(proc: subprocess.Popen, log: Path, timeout: float = 30.0) -> int:
    """Wait for the process to end; it is killed (and the test fails) if it does not."""
    try:
        return proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        pytest.fail(f"planner still running {timeout} s after the stop request:\n{log.read_text()}")


@pytest.mark.slow
@pytest.mark.parametrize("how", ["SIGINT idle", "SIGTERM idle", "SIGINT solving", "SIGTERM solving",
                                 "SIGINT replanning", "lifecycle shutdown"])
def test_process_stops_on_request_with_sim_time_and_no_clock(tmp_path, how):
    """Exit 0 and no traceback; during a solve the goal is answered canceled by shutdown."""
    from foci_ros.ros.client import PlanClient
    from lifecycle_msgs.msg import Transition as T
    ns = "/stop_" + how.replace(" ", "_").lower()
    extra = SLOW if "solving" in how else ({"planning.replan_rate": "10.0"} if "replanning" in how else None)
    proc, log = _start(tmp_path, ns, extra)
    client = PlanClient(ros_domain_id(), namespace=ns)

    def wait_log(text):
        deadline = time.time() + 120
        while text not in log.read_text() and time.time() < deadline:
            time.sleep(0.05)
        assert text in log.read_text(), log.read_text()

    try:
        assert client.wait_for_planner(120.0), log.read_text()
        if "solving" in how or "replanning" in how:
            client.send_goal(np.array([1.5, 0.0, 0.55, math.pi / 2]))
            # solving: the goal is being planned; replanning: it was answered and its replan loop runs
            wait_log("goal #1 from goal_pose" if "solving" in how else "NONE (0): goal #1")
        if how.startswith("SIG"):
            proc.send_signal(signal.SIGINT if how.startswith("SIGINT") else signal.SIGTERM)
        else:
            svc = _Lifecycle(client.node, ns)
            assert not svc.transition(T.TRANSITION_CONFIGURE)  # invalid while active: refused, alive
            assert proc.poll() is None
            assert svc.transition(T.TRANSITION_ACTIVE_SHUTDOWN)
        rc = _end(proc, log)
    finally:
        client.close()
        if proc.poll() is None:
            proc.kill()
    text = log.read_text()
    assert rc == 0, text
    assert "Traceback" not in text and "terminate called" not in text, text
    assert "did not finish" not in text, text  # the orderly path, not the watchdog
    if "solving" in how:
        assert "canceled by shutdown" in text, text
    if how == "lifecycle shutdown":
        assert "refused in state 'active'" in text and "finalized" in text, text



# ---------------------------------------------------------------------------- a busy worker

@pytest.mark.slow
def test_a_busy_planner_thread_is_not_waited_for_and_its_goal_is_answered():
    """A stop request while the planner thread is in a step no cancel check reaches (a CasADi
    solver build): the goal is answered "canceled by shutdown" by the stopping thread within
    the join timeout, exactly once, and the thread's own late answer is dropped."""
    import threading
    lc = NodeHarness(namespace="/busy_worker")
    release, entered = threading.Event(), threading.Event()

    def uninterruptible(start, goal, **kwargs):  # ignores its cancel check, like a build
        entered.set()
        release.wait(60.0)
        return real_plan(start, goal, **kwargs)

    real_plan = lc.node.planner.plan
    lc.node.planner.plan = uninterruptible
    sent = []  # every answer the node publishes, recorded on the publishing thread
    real_diag = lc.node._publish_diagnostics

    def recording(extra=None):
        if extra and "goal_code" in extra:
            sent.append((extra["goal_stamp"], extra["goal_code"]))
        real_diag(extra)

    lc.node._publish_diagnostics = recording
    try:
        key = lc.send(1.5, 0.0, math.pi / 2)
        assert entered.wait(60.0), "the goal never reached the planner"
        t0 = time.monotonic()
        assert lc.node.stop_worker("canceled by shutdown", timeout=0.3) is False
        assert time.monotonic() - t0 < 0.3 + 5.0  # bounded by the join timeout, not the step
        answer = lc.wait_answer(key, 30.0)
        assert answer is not None and answer["goal_code"] == "CANCELED", answer
        assert "canceled by shutdown" in answer["goal_message"] and "not waited for" in answer["goal_message"]
        release.set()
        assert lc.wait_until(lambda: lc.node.goals.running is None, 60.0)  # the thread ended its goal
        assert [c for k, c in sent if k == key] == ["CANCELED"]
        assert not [p for p in lc.paths if p.poses]  # its late result was never published
    finally:
        release.set()
        lc.close()


@pytest.mark.slow  # a node and its executor, ~2 s
def test_a_callback_in_flight_at_teardown_is_waited_for_and_its_exception_retrieved(capfd):
    """rclpy's ``Executor.shutdown`` returns while a callback still runs; destroying the node
    under it made the callback raise into a task nobody read, and rclpy printed "The following
    exception was never retrieved" whenever the garbage collector met it (CI: in an unrelated
    later test's stderr). :func:`drain_executor` waits for the callback and retrieves what it
    raised, so destroying the node afterwards leaves nothing to print."""
    import gc
    import threading

    import rclpy
    from rclpy.executors import MultiThreadedExecutor
    from std_msgs.msg import Empty

    from foci_ros.ros.process import drain_executor

    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=ros_domain_id())
    node = rclpy.create_node("teardown_probe", context=ctx)
    pub = node.create_publisher(Empty, "teardown_probe", 1)
    started, release, finished = threading.Event(), threading.Event(), threading.Event()

    def callback():
        if started.is_set():
            return
        started.set()
        release.wait(30)
        try:
            pub.publish(Empty())  # the node is being torn down: this may raise
            raise RuntimeError("callback ended during teardown")
        finally:
            finished.set()

    node.create_timer(0.01, callback)
    executor = MultiThreadedExecutor(num_threads=2, context=ctx)
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    try:
        assert started.wait(30), "the timer callback never ran"
        assert executor.shutdown(timeout_sec=0.5)  # returns at once though the callback runs
        spinner.join(10)
        assert not finished.is_set(), "shutdown waited after all: the premise of the helper"
        threading.Timer(0.2, release.set).start()
        raised = drain_executor(executor, 30.0)
        assert finished.is_set(), "drain_executor returned before the callback ended"
        assert [str(e) for e in raised] == ["callback ended during teardown"]
    finally:
        release.set()
        node.destroy_node()
        drain_executor(executor, 0.0)
        ctx.try_shutdown()
    del executor, spinner
    gc.collect()
    assert "never retrieved" not in capfd.readouterr().err


@pytest.mark.slow  # a node and its executor, ~2 s
def test_the_spinner_ends_before_the_executor_is_shut_down():
    """Spinner.close stops the spin thread between steps, then shuts the executor down: no
    "cannot use Destroyable" in the spin thread (Executor.shutdown destroys its guard
    conditions under a thread still in spin(); the suite saw it in the client's spin thread)."""
    import threading

    import rclpy
    from rclpy.executors import MultiThreadedExecutor, SingleThreadedExecutor
    from std_msgs.msg import Empty

    from foci_ros.ros.process import Spinner, drain_executor

    errors = []
    old_hook = threading.excepthook
    threading.excepthook = lambda args: errors.append(args.exc_value)
    try:
        for k in range(12):
            ctx = rclpy.Context()
            rclpy.init(context=ctx, domain_id=ros_domain_id())
            node = rclpy.create_node(f"spinner_probe_{k}", context=ctx)
            pub = node.create_publisher(Empty, "spinner_probe", 10)
            ticks = []
            node.create_timer(0.001, lambda: (ticks.append(1), pub.publish(Empty())))
            ex = (MultiThreadedExecutor(num_threads=2, context=ctx) if k % 2 else SingleThreadedExecutor(context=ctx))
            ex.add_node(node)
            ended = threading.Event()
            sp = Spinner(ex, ended.set, name=f"probe-{k}", label="probe").start()
            deadline = time.time() + 30
            while len(ticks) < 5 and time.time() < deadline:
                time.sleep(0.005)
            assert len(ticks) >= 5, "the spinner does not spin"
            sp.close(10.0)
            assert ended.is_set() and not sp.thread.is_alive()
            node.destroy_node()
            assert drain_executor(ex, 0.0) == []
            ctx.try_shutdown()
    finally:
        threading.excepthook = old_hook
    assert errors == [], [repr(e) for e in errors]
