"""The edge action server: goals and cancels as Zenoh queryables, execution on a worker thread.

It serves ``action/goal`` and ``action/cancel`` (queryables), puts ``action/feedback``, ``action/result`` and
``action/log`` and watches cloud presence: the edge's I/O contract in :mod:`progvlm.edge.node` lists each
with its schema, rate and QoS. It reads no scene from the bus: safety checks goals, and the executor runs
them, against the scenes this process made, which its owner hands to ``safety.scenes`` in process
(:meth:`~progvlm.edge.node.EdgeNode.publish`), so a scene another client puts on the scene key is never
acted on.

A goal is checked by :class:`~progvlm.edge.control.safety.Safety` inside the query
callback and answered accept/reject at once; an accepted goal runs on the worker. A
refusal is also published as an ``action_result`` with status ``refused`` (except a
duplicate, whose id belongs to the original goal's result). Every answered goal, accepted or
refused, is then published with its reply on ``action/log``, after the reply left.
Every accepted goal and every result (refusals too) is kept in a bounded :class:`ResultStore`
served on ``action/results`` by goal id, so a cloud that missed a result (dead, or cut off when it left)
fetches it. Results and the goal log leave through the bus's sender thread and feedback is a ``drop``
stream: no put made while a goal runs waits on the network. A result that is not ``succeeded`` names the
calls that did not run (``remaining``).
One goal runs at a time (another is refused with ``busy``). With ``inline=True`` no worker
thread starts: the owner runs accepted goals on its own thread with :meth:`run_pending`
(the sim's lockstep mode, where sim time advances only when the edge steps it).
``on_result`` is called after every published result, refusals included. A cancel stops the motion
within one control cycle. When every cloud liveliness token is gone (after one was
seen), the server finishes the current primitive, then holds: it starts no new
primitive and refuses new goals with ``holding`` until a cloud is back.

Run it in a process with ``with Bus(settings) as bus, ActionServer(bus, keys, executor): ...``.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable
from types import TracebackType
from typing import Self

import numpy as np
from progvlm.common import keys as K
from progvlm.common import streams
from progvlm.common.actions import ValidatedCall
from progvlm.common.bus import Bus
from progvlm.common.errors import SafetyRefusal
from progvlm.common.messages import (
    ActionFeedback,
    ActionGoal,
    ActionResult,
    CancelReply,
    CancelRequest,
    GoalLog,
    GoalReply,
)
from progvlm.edge.control.cycle_time import RobotTime
from progvlm.edge.control.executor import Executor
from progvlm.edge.control.report import Progress
from progvlm.edge.control.results import ResultStore
from progvlm.edge.control.safety import Safety

log = logging.getLogger(__name__)
_STATUS = {"succeeded": "succeeded", "failed": "failed", "canceled": "canceled"}


class ActionServer:
    """Serves one robot's action keys on ``bus`` with ``executor``; ``safety`` defaults to one built from its config."""

    def __init__(self, bus: Bus, keys: K.RobotKeys, executor: Executor, safety: Safety | None = None,
                 inline: bool = False) -> None:
        self.bus, self.keys, self.executor = bus, keys, executor
        self.safety = safety or Safety(executor.config, executor.kin)
        self._lock = threading.Lock()
        self._queue: queue.Queue[tuple[ActionGoal, list[ValidatedCall]] | None] = queue.Queue()
        self._current: str | None = None
        self._clouds: set[str] = set()
        self._seen_cloud = False
        self._worker: threading.Thread | None = None
        self.inline = inline
        self.results = ResultStore()
        """Every goal this process accepted, and every result it published: served on ``action/results``."""
        self.on_accept: Callable[[ActionGoal], None] | None = None
        """Called with each accepted goal, before it runs (the edge node points perception at its object)."""
        self.on_result: Callable[[ActionResult], None] | None = None
        """Called after each result is published (refusals too), on the thread that published it."""
        self.execute_s = 0.0
        """Wall seconds spent executing goals (IK, trajectories, the robot's commands), less the transport
        time (feedback and state puts) this bus accrued meanwhile."""
        self.robot_time = RobotTime()
        """Robot-clock seconds of the goals run, by subtask and primitive (where a cycle's time goes)."""
        executor.on_progress = self._on_progress

    # --- lifecycle ------------------------------------------------------------------------
    def start(self) -> Self:
        self._feedback = self.bus.publisher(streams.FEEDBACK, self.keys)
        self._result = self.bus.publisher(streams.RESULT, self.keys, queued=True)
        self._log = self.bus.publisher(streams.GOAL_LOG, self.keys, queued=True)
        self.bus.watch_liveliness(streams.CLOUD_ALIVE, self.keys, self._on_cloud)
        self.bus.queryable(streams.GOAL, self.keys, self._on_goal, on_replied=self._log_goal)
        self.bus.queryable(streams.CANCEL, self.keys, self._on_cancel)
        self.bus.queryable(streams.RESULTS, self.keys, self.results.reply)
        if not self.inline:
            self._worker = threading.Thread(target=self._work, name="edge-action-worker", daemon=True)
            self._worker.start()
        return self

    def close(self) -> None:
        self.executor.cancel()
        self._queue.put(None)
        if self._worker is not None:
            self._worker.join(timeout=5.0)
            self._worker = None

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    @property
    def busy(self) -> bool:
        """A goal is accepted and has not finished running (its result is published right after)."""
        return self._current is not None

    # --- presence -------------------------------------------------------------------------
    @property
    def holding(self) -> bool:
        """True once a cloud was seen and none is alive now."""
        with self._lock:
            return self._seen_cloud and not self._clouds

    def _on_cloud(self, key: str, alive: bool) -> None:
        with self._lock:
            was_holding = self._seen_cloud and not self._clouds
            if alive:
                self._clouds.add(key)
                self._seen_cloud = True
            else:
                self._clouds.discard(key)
        if not alive:
            log.warning("cloud %s went away; %s", key, "holding" if self.holding else "others remain")
        elif was_holding:
            log.warning("cloud %s is back; holding ends", key)

    # --- queries --------------------------------------------------------------------------
    def _on_goal(self, goal: ActionGoal) -> GoalReply:
        try:
            self.safety.remember(goal.goal_id)  # first: a goal id is answered once, whatever else is true
            with self._lock:
                if self._seen_cloud and not self._clouds:
                    raise SafetyRefusal("holding", "no cloud is alive; the edge is holding")
                if self._current is not None:
                    raise SafetyRefusal("busy", f"goal {self._current!r} is still running")
                self._current = goal.goal_id  # reserve, so two queries cannot both be accepted
            try:
                st = self.executor.robot.state()
                calls = self.safety.check_goal(goal, st.stamp_ns, st.q, st.T_base_ee, self.executor.held,
                                               remember=False)
            except Exception:
                with self._lock:
                    self._current = None
                raise
        except SafetyRefusal as exc:
            log.warning("goal %s refused: %s: %s", goal.goal_id, exc.code, exc.reason)
            if exc.code != "duplicate_goal":  # the original goal's result owns that id
                self._publish_result(ActionResult(goal_id=goal.goal_id, status="refused", error_code=exc.code,
                                                  remaining=[c.name[:64] for c in goal.calls],
                                                  error=exc.reason[:4096]))
            return GoalReply(goal_id=goal.goal_id, accepted=False, reason_code=exc.code, reason=exc.reason[:4096])
        self.results.running(goal.goal_id)
        if self.on_accept is not None:
            self.on_accept(goal)
        self._queue.put((goal, calls))
        return GoalReply(goal_id=goal.goal_id, accepted=True)

    def _log_goal(self, goal: ActionGoal, reply: GoalReply) -> None:
        """Publish the answered goal on ``action/log``, after its reply left, for taps and recorders."""
        self._log.put(GoalLog.of(goal, reply))

    def _on_cancel(self, req: CancelRequest) -> CancelReply:
        with self._lock:
            running = self._current == req.goal_id
        if not running:
            return CancelReply(goal_id=req.goal_id, canceled=False, reason="that goal is not running")
        self.executor.cancel()
        return CancelReply(goal_id=req.goal_id, canceled=True)

    # --- worker ---------------------------------------------------------------------------
    def _work(self) -> None:
        while True:
            item = self._queue.get()
            if item is None:
                return
            self._run(*item)

    def run_pending(self) -> bool:
        """Inline mode: run the next accepted goal, if any, on the calling thread; True if one ran."""
        try:
            item = self._queue.get_nowait()
        except queue.Empty:
            return False
        if item is None:
            return False
        self._run(*item)
        return True

    def _run(self, goal: ActionGoal, calls: list[ValidatedCall]) -> None:
        t0, tx0 = time.perf_counter(), self.bus.transport_s
        try:
            report = self.executor.run(calls, self.safety.scenes.latest, between=lambda _i: not self.holding)
            self.robot_time.add(goal.subtask_id, report.robot_time_s)
            status = "aborted" if report.error_code == "holding" else _STATUS[report.status]
            measured = {k[:64]: v for k, v in list(report.measured.items())[:64]}
            done = len(calls) if status == "succeeded" else min(report.calls_completed, len(calls))
            result = ActionResult(goal_id=goal.goal_id, status=status, calls_completed=report.calls_completed,
                                  remaining=[c.name[:64] for c in goal.calls[done:]],
                                  measured=measured, error_code=report.error_code[:64], error=report.error[:4096])
        except Exception as exc:  # noqa: BLE001 - a result must always be published
            log.exception("goal %s crashed", goal.goal_id)
            result = ActionResult(goal_id=goal.goal_id, status="aborted", error_code=type(exc).__name__[:64],
                                  remaining=[c.name[:64] for c in goal.calls], error=str(exc)[:4096])
        if result.remaining:
            log.warning("goal %s %s after %d call(s); not run: %s", goal.goal_id, result.status,
                        result.calls_completed, ", ".join(result.remaining))
        self.execute_s += time.perf_counter() - t0 - (self.bus.transport_s - tx0)
        with self._lock:
            self._current = None
        self._publish_result(result)

    def _publish_result(self, result: ActionResult) -> None:
        self.results.done(result)  # first: the store holds it even if the put is lost
        try:
            self.results.done(self._result.put(result))  # the stamped copy, as the wire carried it
        except Exception:  # noqa: BLE001 - transport trouble must not kill the worker
            log.exception("could not publish result for %s", result.goal_id)
        if self.on_result is not None:
            self.on_result(result)

    def _on_progress(self, p: Progress) -> None:
        with self._lock:
            goal_id = self._current
        if goal_id is None:
            return
        try:
            self._feedback.put(ActionFeedback(
                goal_id=goal_id, call_index=p.call_index, call_name=p.call_name, phase=p.phase, progress=p.progress,
                wrench_ee=np.asarray(p.state.wrench_ee, dtype=float), p_base_ee=np.asarray(p.state.T_base_ee[:3, 3]),
            ))
        except Exception:  # noqa: BLE001
            log.debug("feedback publish failed", exc_info=True)
