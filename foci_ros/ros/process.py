"""The planner process's life: signals, the executor thread and a shutdown bounded by design.

:func:`run` is what ``main`` of :mod:`foci_ros.ros.planner_node` does with the node it builds:
the executor spins on a daemon thread while the main thread only waits for a stop request
(SIGINT, SIGTERM, the lifecycle *shutdown* transition, or the executor ending); the clean-up
then runs under a watchdog. Nothing waits on ROS time, so ``use_sim_time`` without ``/clock``
changes nothing.
"""
from __future__ import annotations

import os
import signal
import sys
import threading
from typing import Any, Callable

import rclpy
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor

__all__ = ["SHUTDOWN_TIMEOUT_S", "WORKER_JOIN_TIMEOUT_S", "Spinner", "drain_executor", "run"]

#: the longest a shutdown may take (signal, lifecycle shutdown) before the process exits anyway
SHUTDOWN_TIMEOUT_S = 2.5
#: how long a stop request waits for the planner thread before answering its goal itself
WORKER_JOIN_TIMEOUT_S = 1.0


class Spinner:
    """An executor spun on a daemon thread that is stopped *before* the executor is shut down.

    rclpy Jazzy's ``Executor.shutdown`` destroys the executor's guard conditions without waiting
    for a thread inside ``spin()``, which then raises "cannot use Destroyable because destruction
    was requested" (seen in the suite as an unhandled exception in the client's spin thread).
    This thread spins in short ``spin_once`` steps and ends between them when :meth:`close`
    asks; only then is the executor shut down and its callbacks drained (:func:`drain_executor`).

    Args:
        executor: the rclpy executor (its nodes added).
        on_end: called when spinning ends for any reason (the process: a stop request).
        name: the thread's name; ``label``: the prefix of the one stderr line a raising
            callback gets (a callback that raises ends the spinning, as ``spin()`` does).
    """

    #: longest a spin step waits for work, seconds (how long :meth:`close` may wait for it)
    STEP_S = 0.05

    def __init__(self, executor, on_end: Callable[[], None] | None = None, *, name: str = "foci-executor",
                 label: str = "planner") -> None:
        self.executor = executor
        self._on_end = on_end
        self._label = label
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, name=name, daemon=True)

    def start(self) -> "Spinner":
        self.thread.start()
        return self

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                self.executor.spin_once(timeout_sec=self.STEP_S)
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        except Exception as exc:  # noqa: BLE001 - a callback raised: stop cleanly and say why
            if not self._stop.is_set():
                print(f"{self._label}: executor stopped: {type(exc).__name__}: {exc}", file=sys.stderr, flush=True)
        finally:
            if self._on_end is not None:
                self._on_end()

    def stop(self, timeout_s: float) -> bool:
        """End the spinning (waits up to ``timeout_s`` for the step in progress); True if it ended."""
        self._stop.set()
        if self.thread.is_alive() and self.thread is not threading.current_thread():
            self.thread.join(timeout_s)
        return not self.thread.is_alive()

    def close(self, timeout_s: float) -> None:
        """Stop spinning, wait (up to ``timeout_s`` each) for the callbacks still running, then
        shut the executor down (a callback that ends after its shutdown raises: the task
        wakes the executor through a guard condition the shutdown destroyed). Destroy the nodes
        afterwards, then :func:`drain_executor` once more with 0."""
        self.stop(timeout_s)
        drain_executor(self.executor, timeout_s)
        self.executor.shutdown(timeout_sec=0)


def drain_executor(executor, timeout_s: float) -> list[BaseException]:
    """Wait up to ``timeout_s`` seconds for the callbacks a ``MultiThreadedExecutor`` still
    runs, and retrieve what they raised; returns those exceptions (the still-running callbacks
    are left alone after the timeout).

    rclpy Jazzy's ``Executor.shutdown(timeout_sec)`` does not wait for callbacks in flight (it
    sets its shut-down flag and then skips the wait that tests the same flag), and the
    multi-threaded executor only retrieves a callback's exception on its next spin. A callback
    still running when its node is destroyed raises "cannot use Destroyable because destruction
    was requested" into a task nobody reads, and rclpy prints "The following exception was never
    retrieved" to stderr whenever the garbage collector meets that task, possibly much later and
    in unrelated code. Call this after ``shutdown`` and before destroying the nodes, and once
    more after destroying them.
    """
    import time

    tasks = list(getattr(executor, "_futures", ()))  # rclpy's own list of submitted callbacks
    deadline = time.monotonic() + max(0.0, timeout_s)
    while any(not t.done() for t in tasks) and time.monotonic() < deadline:
        time.sleep(0.01)
    raised = []
    for t in tasks:
        if t.done():
            exc = t.exception()  # marks it retrieved
            if exc is not None:
                raised.append(exc)
    return raised


def _force_exit(code: int) -> None:
    print(f"planner: shutdown did not finish within {SHUTDOWN_TIMEOUT_S} s; exiting",
          file=sys.stderr, flush=True)
    os._exit(code)


def run(make_node: Callable[[Callable[[], None]], Any], args: list[str] | None = None) -> int:
    """Build the node (``make_node(on_finalized)``; ``on_finalized`` asks the process to stop),
    spin it until a stop request, shut down within :data:`SHUTDOWN_TIMEOUT_S`; returns the exit
    code (0 on SIGINT / SIGTERM, 1 when the node could not be built).

    The signal handlers are installed whatever the inherited disposition is (a node started
    from a script's background job inherits SIGINT *ignored*; rclpy's own handlers would
    override that too). rclpy's handlers themselves stay off, so the context stays valid until
    the running goal has been answered "canceled by shutdown". The clean-up (the node's
    ``stop_worker``: cancel the solve, join the planner thread for :data:`WORKER_JOIN_TIMEOUT_S`
    and answer its goal from here when it is busy in an uninterruptible step such as a solver
    build; shut the executor down; destroy the node) runs under a watchdog that ends the
    process after :data:`SHUTDOWN_TIMEOUT_S` whatever blocks (a callback, DDS).
    """
    from rclpy.signals import SignalHandlerOptions

    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = threading.Event()

    def interrupt(signum, frame) -> None:  # while the node is being built: abort the build
        raise KeyboardInterrupt

    signal.signal(signal.SIGINT, interrupt)
    signal.signal(signal.SIGTERM, interrupt)
    node = None
    executor = None
    spinner = None
    code = 0
    try:
        node = make_node(stop.set)
        # from here on a signal only sets the stop request; the main thread does the rest
        signal.signal(signal.SIGINT, lambda signum, frame: stop.set())
        signal.signal(signal.SIGTERM, lambda signum, frame: stop.set())
        executor = MultiThreadedExecutor(num_threads=4)
        executor.add_node(node)
        spinner = Spinner(executor, stop.set).start()
        while not stop.wait(0.2):  # short waits: a signal handler runs at once
            pass
    except KeyboardInterrupt:
        pass
    except Exception as exc:  # noqa: BLE001 - start-up failure: one clear line, non-zero exit
        print(f"planner: {type(exc).__name__}: {exc}", file=sys.stderr)
        code = 1
    finally:
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # a second Ctrl-C must not interrupt cleanup
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        watchdog = threading.Timer(SHUTDOWN_TIMEOUT_S, _force_exit, args=(code,))
        watchdog.daemon = True
        watchdog.start()
        if node is not None:  # the running goal is answered here if the worker is busy
            node.stop_worker("canceled by shutdown")
        if spinner is not None:  # callbacks in flight (an action's result) get a moment; a
            spinner.close(0.5)   # thread still in rcl_wait at exit can abort the process
        elif executor is not None:
            executor.shutdown(timeout_sec=0)
        if node is not None:
            node.destroy_node()
        if executor is not None:
            drain_executor(executor, 0.0)
        rclpy.try_shutdown()  # also finalizes ROS logging
        watchdog.cancel()
        if node is not None and any(t.is_alive() for t in node.abandoned_workers):
            # a planner thread still inside native code (a solver build) when the libraries'
            # static destructors run at exit aborts the process ("terminate called ..."):
            # everything is answered and released, so leave without running them
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(code)
    return code
