"""GoalQueue: the newest goal wins, every request is answered once (ROS-free)."""
import threading

import numpy as np

from foci_ros.ros.goal_queue import GoalQueue


def _push(q, x, source="goal_pose"):
    return q.push(np.array([x, 0.0, 0.55, 0.0]), 0.0, f"{x}.000000000", source)


def test_newer_request_replaces_the_queued_one_and_preempts_the_running_one():
    q = GoalQueue()
    a, dropped, running = _push(q, 1.0)
    assert (a.seq, dropped, running) == (1, None, None)
    assert q.take() is a and q.running is a
    b, dropped, running = _push(q, 2.0, "compute_path_to_pose")
    assert dropped is None and running is a
    assert "preempted" in q.cancel_reason(a) and "compute_path_to_pose (#2)" in q.cancel_reason(a)
    c, dropped, running = _push(q, 3.0)
    assert dropped is b and running is a and c.seq == 3
    assert "(#2)" in q.cancel_reason(a)  # the first reason is kept
    q.finished(a)
    assert q.running is None and q.take() is c
    assert q.cancel_reason(c) == ""


def test_cancel_queued_running_and_decided():
    q = GoalQueue()
    a, _, _ = _push(q, 1.0)
    assert q.cancel(a.seq, "client") == ("queued", a) and q.queued is None
    b, _, _ = _push(q, 2.0)
    q.take()
    assert q.cancel(b.seq, "client") == ("running", b) and q.cancel_reason(b) == "client"
    q.finished(b)
    assert q.cancel(b.seq, "again") == ("", None)
    assert q.cancel(99, "unknown") == ("", None)


def test_cancel_all_and_answer_claimed_once():
    q = GoalQueue()
    a, _, _ = _push(q, 1.0)
    q.take()
    b, _, _ = _push(q, 2.0)
    queued, running = q.cancel_all("shutdown")
    assert queued is b and running is a and q.queued is None
    assert "preempted" in q.cancel_reason(a)  # already preempted by b: reason kept
    assert q.claim_answer(b) and not q.claim_answer(b)


def test_take_blocks_until_a_request_or_stop():
    q = GoalQueue()
    got = []
    t = threading.Thread(target=lambda: got.append(q.take()))
    t.start()
    a, _, _ = _push(q, 1.0)
    t.join(timeout=5.0)
    assert got == [a]
    t = threading.Thread(target=lambda: got.append(q.take()))
    t.start()
    q.stop()
    t.join(timeout=5.0)
    assert not t.is_alive() and got[-1] is None
    q.restart()
    _push(q, 2.0)
    assert q.take().seq == 2


def test_each_request_has_its_own_cancel_check():
    # a solve polls its own request's check: preempting / canceling one never stops the next
    q = GoalQueue()
    a, _, _ = _push(q, 1.0)
    q.take()
    check_a = q.cancel_check(a)
    assert not check_a()
    b, _, _ = _push(q, 2.0)                 # preempts a
    check_b = q.cancel_check(b)
    assert check_a() and not check_b()
    q.finished(a)
    q.take()
    assert not check_b()                    # a's cancel does not leak into b's solve
    assert q.cancel(b.seq, "client") == ("running", b) and check_b()
    c, _, _ = _push(q, 3.0)
    check_c = q.cancel_check(c)
    q.stop()                                # shutting down stops every solve
    assert check_c()


def test_a_worker_of_an_older_generation_takes_no_more_requests():
    # a worker still busy when its node was cleaned up must not plan the next configure's goals
    q = GoalQueue()
    old = q.restart()
    got = []
    t = threading.Thread(target=lambda: got.append(q.take(old)))
    t.start()
    new = q.restart()                       # configure again: a new worker, a new generation
    t.join(timeout=5.0)
    assert not t.is_alive() and got == [None] and new == old + 1
    a, _, _ = _push(q, 1.0)
    assert q.take(old) is None and q.queued is a  # the old one gets nothing, even when one waits
    assert q.take(new) is a
