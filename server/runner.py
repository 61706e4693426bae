"""The simulation thread: paces ``Twin.step`` at 1 kHz of wall time and publishes snapshots.

One thread owns the Twin (and so its MuJoCo data); nothing else ever touches it.

* Pacing: sleep to the next tick's deadline (``anchor + k·dt/speed``); when the thread is late
  it catches up in batches of at most ``max_catchup_s`` of sim time per loop, and when it is
  more than ``max_lag_s`` behind it drops the lag (re-anchors, counted in ``overruns``) rather
  than racing. ``speed = inf`` steps as fast as the CPU allows. ``late_loops`` counts the loops
  that found the sim more than ``max_catchup_s`` behind its schedule (more than one batch can
  make up: a tick that overran by that much), ``max_lag_ms`` the largest lag seen.
* Commands: ``submit(fn)`` queues ``fn(twin)``; the thread applies it *between* ticks and
  completes the returned ``concurrent.futures.Future`` with the result or the exception.
  ``call(fn)`` is the asyncio flavour. Clock controls (pause, resume, step, speed, reset) go
  through the same queue, so they are ordered with the other commands. A step runs in chunks
  of ``STEP_CHUNK_TICKS``: after each chunk its rest goes to the back of the queue, so a GO
  sent during a long step is applied between two chunks, not after the whole step.
* Publication: about ``publish_hz`` times a second of wall time (and after every clock
  command) the thread builds an immutable :class:`Frame` (snapshot, its dict, copies of
  qpos/qvel/mocap for the 3D view, the events new since the last frame, the tick's wall-clock
  time) and swaps it in as ``latest``; subscribers are called with it and must not block
  (they hand the frame to their own thread or loop). The thread never waits on a client.
"""

from __future__ import annotations

import asyncio
import collections
import concurrent.futures
import logging
import math
import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, TypeVar

from server.events import EventTracker
from server.frames import Frame, TwinLike
from server.jobs import Again, JobQueue
from server.memory import release_freed

if TYPE_CHECKING:
    from sim.snapshot import Snapshot

T = TypeVar("T")
log = logging.getLogger("cotwin.server")

#: ``step(n)`` runs in chunks of at most this many ticks; the commands queued meanwhile are
#: served between two chunks (a GO is not held up behind a long step)
STEP_CHUNK_TICKS = 20


class RunnerStopped(RuntimeError):
    """A command was submitted to a runner that is not running."""


#: how long a start may take [s]: building the twin, and its first tick, which on a machine
#: whose numba cache is cold compiles the kernels (about 10 s of CPU, several times that on a
#: loaded machine; sim.kernels). ``start`` waits this long for the twin, and the app's start-up
#: this long for the first command (which runs after that first tick).
START_TIMEOUT_S = 120.0


class SimRunner:
    """Owns one Twin in a background thread; see the module docstring."""

    def __init__(
        self,
        twin_factory: Callable[[], TwinLike],
        *,
        speed: float = 1.0,
        publish_hz: float = 60.0,
        max_catchup_s: float = 0.05,
        max_lag_s: float = 0.5,
        start_paused: bool = False,
    ) -> None:
        if not speed > 0:
            raise ValueError("speed must be > 0 (inf = as fast as possible)")
        self._factory = twin_factory
        self._speed = float(speed)
        self._publish_period = 1.0 / float(publish_hz)
        self._max_catchup_s = max_catchup_s
        self._max_lag_s = max_lag_s
        self._paused = start_paused
        self._cmds = JobQueue()
        self._broken_subs: set[int] = set()
        self._subs: tuple[Callable[[Frame], None], ...] = ()
        self._subs_lock = threading.Lock()
        self._latest: Frame | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._ready = threading.Event()
        self._start_error: BaseException | None = None
        self._twin: TwinLike | None = None
        # Sim-thread state (written by the sim thread only).
        self._seq = 0
        self._generation = 0
        self._ticks = 0
        self._overruns = 0
        self._late_loops = 0
        self._lag_peak_s = 0.0
        self._step_cost_s = 0.0
        self._error: str | None = None
        self._rtf_window: collections.deque[tuple[float, float]] = collections.deque()
        self._rtf = 0.0
        self._events = EventTracker()
        self.dt = 0.001

    # ------------------------------------------------------------------ lifecycle

    def start(self, timeout: float = START_TIMEOUT_S) -> None:
        """Build the Twin in the sim thread and start pacing; raises if the Twin fails."""
        if self._thread is not None:
            raise RuntimeError("runner already started")
        self._thread = threading.Thread(target=self._main, name="cotwin-sim", daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout):
            raise TimeoutError("the twin did not start in time")
        if self._start_error is not None:
            raise RuntimeError(f"the twin failed to start: {self._start_error!r}")

    def stop(self, timeout: float = 5.0) -> None:
        """Stop the thread (pending commands fail with RunnerStopped)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
        self._fail_pending()

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive() and not self._stop.is_set()

    # ------------------------------------------------------------------ commands

    def submit(self, fn: Callable[[TwinLike], T]) -> concurrent.futures.Future[T]:
        """Queue ``fn(twin)`` to run in the sim thread between two ticks."""
        fut: concurrent.futures.Future[T] = concurrent.futures.Future()
        if not self.running:
            fut.set_exception(RunnerStopped("the simulation is not running"))
            return fut
        self._cmds.put(fn, fut)
        return fut

    async def call(self, fn: Callable[[TwinLike], T], timeout: float = 10.0) -> T:
        """``submit`` from asyncio: await the command's result (or its exception)."""
        return await asyncio.wait_for(asyncio.wrap_future(self.submit(fn)), timeout)

    def call_sync(self, fn: Callable[[TwinLike], T], timeout: float = 10.0) -> T:
        return self.submit(fn).result(timeout)

    def pause(self) -> concurrent.futures.Future[None]:
        return self.submit(lambda _t: self._set_paused(True))

    def resume(self) -> concurrent.futures.Future[None]:
        return self.submit(lambda _t: self._set_paused(False))

    def step(self, n: int = 1) -> concurrent.futures.Future[Any]:
        """Pause, then advance exactly ``n`` ticks, in chunks of ``STEP_CHUNK_TICKS``: the
        commands queued meanwhile run between two chunks (in the order they came)."""
        return self.submit(lambda twin: self._step_chunk(twin, int(n)))

    def set_speed(self, factor: float) -> concurrent.futures.Future[None]:
        """Target real-time factor (``math.inf`` = as fast as possible)."""
        if not factor > 0:
            raise ValueError("speed must be > 0")
        return self.submit(lambda _t: self._apply_speed(factor))

    def reset(self, seed: int | None = None) -> concurrent.futures.Future[None]:
        return self.submit(lambda twin: self._reset(twin, seed))

    async def call_published(self, fn: Callable[[TwinLike], T], timeout: float = 10.0) -> T:
        """``call(fn)``, then publish a frame of the twin as it is, in the same trip through
        the queue (a command's effect while paused, when no tick publishes one)."""

        def run(twin: TwinLike) -> T:
            out = fn(twin)
            self._publish(twin, twin.snapshot())
            return out

        return await self.call(run, timeout)

    def publish_now(self) -> concurrent.futures.Future[None]:
        """Publish a frame of the twin as it is now (a command's effect while paused, when no
        tick publishes one)."""
        return self.submit(lambda twin: self._publish(twin, twin.snapshot()))

    # ------------------------------------------------------------------ publication

    @property
    def latest(self) -> Frame | None:
        return self._latest

    def subscribe(self, callback: Callable[[Frame], None]) -> Callable[[], None]:
        """Call ``callback(frame)`` in the sim thread on every publication (must not block)."""
        with self._subs_lock:
            self._subs = (*self._subs, callback)

        def unsubscribe() -> None:
            with self._subs_lock:
                self._subs = tuple(s for s in self._subs if s is not callback)

        return unsubscribe

    def status(self) -> dict[str, Any]:
        frame = self._latest
        return {
            "running": self.running,
            "paused": self._paused,
            "speed": None if math.isinf(self._speed) else self._speed,
            "rtf": round(self._rtf, 4),
            "sim_time_s": frame.sim_time_s if frame else 0.0,
            "ticks": self._ticks,
            "generation": self._generation,
            "overruns": self._overruns,
            "late_loops": self._late_loops,
            "max_lag_ms": round(self._lag_peak_s * 1e3, 3),
            "step_cost_ms": round(self._step_cost_s * 1e3, 4),
            "error": self._error,
        }

    # ------------------------------------------------------------------ sim thread

    def _main(self) -> None:
        try:
            twin = self._factory()
            self._twin = twin
            self.dt = float(twin.dt)
            self._publish(twin, twin.snapshot())
        except BaseException as exc:  # reported to start()
            self._start_error = exc
            self._ready.set()
            return
        self._ready.set()
        try:
            self._loop(twin)
        finally:
            self._stop.set()
            self._fail_pending()

    def _loop(self, twin: TwinLike) -> None:
        dt = self.dt
        self._anchor(time.perf_counter())
        next_pub = time.perf_counter() + self._publish_period
        while not self._stop.is_set():
            self._drain(twin)
            if self._paused or self._error is not None:
                self._wait_command(0.01)
                self._anchor(time.perf_counter())
                next_pub = time.perf_counter() + self._publish_period
                continue
            now = time.perf_counter()
            if math.isinf(self._speed):
                n = max(1, int(0.005 / dt))
            else:
                due = int((now - self._anchor_wall) * self._speed / dt) - self._anchor_ticks
                if due <= 0:
                    deadline = self._anchor_wall + (self._anchor_ticks + 1) * dt / self._speed
                    self._sleep_until(deadline, next_pub)
                    continue
                lag = due * dt / self._speed  # [s of wall time]
                self._lag_peak_s = max(self._lag_peak_s, lag)
                if lag > self._max_catchup_s:
                    self._late_loops += 1
                if due * dt > self._max_lag_s:
                    # Far behind (GC pause, CPU starved): drop the lag instead of racing.
                    self._overruns += 1
                    self._anchor(now)
                    due = 1
                n = min(due, max(1, int(self._max_catchup_s / dt)))
            if not self._advance(twin, n):
                continue
            now = time.perf_counter()
            if now >= next_pub:
                try:
                    self._publish(twin, twin.snapshot())
                except Exception as exc:  # a snapshot that cannot be published: stop, serve
                    log.exception("the sim thread could not publish a frame; stepping stops")
                    self._error = f"publish: {type(exc).__name__}: {exc}"
                next_pub += self._publish_period
                if next_pub < now:
                    next_pub = now + self._publish_period

    def _advance(self, twin: TwinLike, n: int) -> bool:
        """Advance n ticks (``advance``: the snapshot is built only when a frame is published);
        False when the twin broke."""
        t0 = time.perf_counter()
        try:
            twin.advance(n)
        except Exception as exc:  # the twin broke: stop stepping, keep serving
            log.exception("the twin failed to step; stepping stops (reset to go on)")
            self._error = f"{type(exc).__name__}: {exc}"
            try:
                self._publish(twin, twin.snapshot())
            except Exception:  # the last good frame stays
                log.exception("no frame of the broken twin could be published")
            return False
        cost = (time.perf_counter() - t0) / n
        ema = self._step_cost_s
        self._step_cost_s = cost if ema == 0 else 0.98 * ema + 0.02 * cost
        self._ticks += n
        self._anchor_ticks += n
        return True

    def _anchor(self, now: float) -> None:
        self._anchor_wall = now
        self._anchor_ticks = 0
        self._rtf_window.clear()

    def _sleep_until(self, deadline: float, next_pub: float) -> None:
        """Sleep to ``deadline`` (never past the next publication), waking for commands."""
        delay = min(deadline, next_pub) - time.perf_counter()
        if delay > 0:
            time.sleep(delay)

    def _wait_command(self, timeout: float) -> None:
        self._cmds.run_one(self._twin, timeout)

    def _drain(self, twin: TwinLike) -> None:
        self._cmds.run_pending(twin)

    def _fail_pending(self) -> None:
        self._cmds.fail_all(lambda: RunnerStopped("the simulation stopped"))

    # Clock commands (run in the sim thread).

    def _set_paused(self, paused: bool) -> None:
        self._paused = paused
        self._anchor(time.perf_counter())
        assert self._twin is not None
        self._publish(self._twin, self._twin.snapshot())

    def _apply_speed(self, factor: float) -> None:
        self._speed = float(factor)
        self._anchor(time.perf_counter())

    def _step_chunk(self, twin: TwinLike, left: int) -> Again | None:
        """One chunk of a step (pausing first); the rest comes back as :class:`Again`."""
        self._paused = True
        k = min(left, STEP_CHUNK_TICKS)
        if k > 0 and not self._advance(twin, k):  # the twin broke (in status): the step ends
            return None
        self._publish(twin, twin.snapshot())
        left -= k
        if left <= 0:
            return None
        return Again(lambda t: self._step_chunk(t, left))

    def _reset(self, twin: TwinLike, seed: int | None) -> None:
        twin.reset(seed)
        release_freed()  # the old cell's memory back to the OS (see server.memory)
        self._generation += 1
        self._error = None
        self._events = EventTracker()
        self._anchor(time.perf_counter())
        self._publish(twin, twin.snapshot())

    def _publish(self, twin: TwinLike, snap: Snapshot) -> None:
        data = snap.to_dict()
        t_wall = time.time()
        sim_time = float(data.get("sim_time_s", 0.0))
        now = time.perf_counter()
        win = self._rtf_window
        if not self._paused:
            win.append((now, sim_time))
            while len(win) > 2 and now - win[0][0] > 1.0:
                win.popleft()
            if len(win) >= 2 and win[-1][0] > win[0][0]:
                self._rtf = (win[-1][1] - win[0][1]) / (win[-1][0] - win[0][0])
        else:
            self._rtf = 0.0
        mj = twin.mj_arrays()
        self._seq += 1
        frame = Frame(
            seq=self._seq,
            generation=self._generation,
            snapshot=snap,
            data=data,
            t_wall_tick=t_wall,
            sim_time_s=sim_time,
            paused=self._paused,
            speed=self._speed,
            rtf=self._rtf,
            events=tuple(self._events.new_events(data)),
            qpos=mj.qpos,
            qvel=mj.qvel,
            mocap_pos=mj.mocap_pos,
            mocap_quat=mj.mocap_quat,
            seed=twin.seed,
        )
        self._latest = frame
        for cb in self._subs:
            try:
                cb(frame)
            except Exception:  # a broken subscriber must not stop the cell: logged once each
                if id(cb) not in self._broken_subs:
                    self._broken_subs.add(id(cb))
                    log.exception("a frame subscriber failed (logged once; it stays subscribed)")
