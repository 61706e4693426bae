"""The sim thread's command queue: ``fn(twin)`` jobs, each completing a future, in order.

Other threads :meth:`JobQueue.put` jobs; the sim thread runs them between two ticks
(:meth:`JobQueue.run_pending`, :meth:`JobQueue.run_one`). A job that has more to do returns
:class:`Again` with its next part, which goes to the back of the queue with the same future
(still running): the jobs queued meanwhile run first. This is how a long ``step`` is chunked.
"""

from __future__ import annotations

import concurrent.futures
import queue
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any


@dataclass(slots=True)
class _Job:
    fn: Callable[[Any], Any]
    future: concurrent.futures.Future[Any]
    started: bool = False  # a later part of a chunked job: the future is already running


@dataclass(frozen=True, slots=True)
class Again:
    """What a chunked job returns while it has more to do: its next part."""

    fn: Callable[[Any], Any]


class JobQueue:
    """FIFO of jobs on one twin (see the module docstring); thread-safe."""

    def __init__(self) -> None:
        self._q: queue.SimpleQueue[_Job] = queue.SimpleQueue()

    def put(self, fn: Callable[[Any], Any], future: concurrent.futures.Future[Any]) -> None:
        self._q.put(_Job(fn, future))

    def run_one(self, twin: Any, timeout: float) -> None:
        """Run the next job, waiting up to ``timeout`` s for one."""
        try:
            job = self._q.get(timeout=timeout)
        except queue.Empty:
            return
        self._run(job, twin)

    def run_pending(self, twin: Any) -> None:
        """Run the jobs queued now (a part re-queued meanwhile waits for the next call)."""
        for _ in range(self._q.qsize()):
            try:
                job = self._q.get_nowait()
            except queue.Empty:
                return
            self._run(job, twin)

    def fail_all(self, exc_factory: Callable[[], BaseException]) -> None:
        """Fail every queued job (the thread is stopping)."""
        while True:
            try:
                job = self._q.get_nowait()
            except queue.Empty:
                return
            if job.started or job.future.set_running_or_notify_cancel():
                job.future.set_exception(exc_factory())

    def _run(self, job: _Job, twin: Any) -> None:
        fut = job.future
        if not job.started and not fut.set_running_or_notify_cancel():
            return  # cancelled before it ran
        try:
            result = job.fn(twin)
        except BaseException as exc:  # the caller gets it (server.errors maps it)
            fut.set_exception(exc)
            return
        if isinstance(result, Again):
            self._q.put(_Job(result.fn, fut, started=True))
        else:
            fut.set_result(result)
