"""Fixed-rate and lock-step pacing of the controller node, on a clock passed in (rtctl.clock).

Fixed rate: absolute deadlines, slept to (``clock.sleep_until_ns``; the real clock is
CLOCK_MONOTONIC with ``clock_nanosleep(TIMER_ABSTIME)``: relative sleeps drift and pick up
timer slack), optionally a short spin before the deadline (``runtime.spin_us``). A tick that
ends after the next deadline is an overrun: the loop skips to the next deadline in the future,
no catch-up bursts (as ros2_control). Per tick it records wake lateness and compute time. The
garbage collector is frozen after start-up and disabled; the young generation is collected
only in slack time, when the tick ended with more than half a period to spare.

Receiving in slack time (``runtime.rx_in_slack``, the default): python-can's recv is most of a
tick's cost (on udp_multicast a select, a recvmsg, a msgpack decode and a Message per frame,
and every own frame comes back), so a thread (SlackReceiver) takes frames off the bus between
ticks, only inside the window the loop opens after each tick, and hands each one to the node
(validation, set assembly) as it arrives, with its arrival time -- the way a drive's CAN
interrupt fills a mailbox that the control task reads. The tick then only reads the newest
consistent estimate. The thread never runs inside a tick: a lock held by the tick keeps the
node's state its own, and outside its window the thread waits on an event, not the GIL. A frame
that arrives inside the tick or in the last ``guard_us`` before a wake-up is handled after that
tick (its age shows it); the tick makes no recv call. On a simulated clock (``ManualClock``,
tests) the receiver runs each window in the loop's thread as it opens (``rx_thread=False``):
the same window, the same order, no thread to race.

Real-time settings (SCHED_FIFO, CPU affinity, mlockall, /dev/cpu_dma_latency) are applied
on request, each with a clear warning where the system refuses.

Lock-step: one tick per Sync frame; the node's time is Sync.Tick x period, the simulator's.
"""
from __future__ import annotations

import array
import collections
import ctypes
import ctypes.util
import gc
import os
import struct
import sys
import threading
import time

from rtctl.clock import MONOTONIC, NS, sleep_until  # noqa: F401  (sleep_until: for the tools)

try:
    _libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
    _libc.mlockall.argtypes = [ctypes.c_int]
except (OSError, AttributeError):  # pragma: no cover - non-Linux
    _libc = None


def poll_budget_s(spin_us: int) -> float:
    """The lock-step poll budget: ``spin_us`` when this process has a second CPU to run on,
    else 0 (on one CPU a poll only keeps the peer we wait for off it)."""
    try:
        cpus = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # pragma: no cover - non-Linux
        cpus = os.cpu_count() or 1
    return spin_us * 1e-6 if cpus > 1 else 0.0


def recv_polling(recv, timeout: float, poll_s: float):
    """``recv(timeout)``, after polling the bus for up to ``poll_s``. In lock-step each side
    waits for the other once per tick; a frame that comes within the budget is taken without
    the sleep and wake-up in between, which can be most of a lock-step tick's wall time."""
    if poll_s > 0.0:
        msg = recv(0.0)
        if msg is not None:
            return msg
        clock = time.monotonic
        end = clock() + poll_s
        while clock() < end:
            msg = recv(0.0)
            if msg is not None:
                return msg
    return recv(timeout)


WRITE_SLICE_NS = 20_000     # lock-step: the flight record is written in slices this long
# entries; above this every frame taken also writes one (a flood must not starve the writer
# into dropping). Half the recorder's default queue: writing in the tick's critical path costs
# more than a backlog written later, so the guard is set high
WRITE_BACKLOG_MAX = 32768


def recv_writing(recv, timeout: float, poll_s: float, writer=None):
    """:func:`recv_polling`, but first, while nothing is on the bus, let ``writer`` (a Recorder
    with ``inline=True``, or None) write its queue in slices of ``WRITE_SLICE_NS``, checking the
    bus between slices: lock-step's own flight record is written in the time this side waits
    for the other, by this thread, so no writer thread competes for the GIL and a core. Both
    loops pass ``writer`` only while the other side computes: from this side's last send until
    the first valid frame of the other side's answer; the rest of the answer follows within
    tens of microseconds, and a slice begun in between would hold it in the socket. A bus
    that is never empty (a flood) would starve the writer: with more than ``WRITE_BACKLOG_MAX``
    entries queued, each frame taken also writes one entry (the flood's own records keep pace)."""
    if writer is not None:
        while True:
            msg = recv(0.0)
            if msg is not None:
                if writer.backlog > WRITE_BACKLOG_MAX:
                    writer.write_for(0)
                return msg
            if not writer.write_for(WRITE_SLICE_NS):
                break
    return recv_polling(recv, timeout, poll_s)


class LoopGC:
    """No collection can start inside a tick, in either loop: everything alive at the start is
    frozen (never scanned again) and automatic collection is off for the loop's run; the loop
    collects the young generation in its slack (fixed rate) or, with ``idle(k)``, every
    ``every`` ticks while this side waits for the other (lock-step). With the collector on, a
    tick could take a full collection of the flight-record queue: tens of milliseconds."""

    def __init__(self, every: int = 64):
        self.every = every

    def start(self) -> "LoopGC":
        gc.collect()
        gc.freeze()
        gc.disable()
        return self

    def idle(self, k: int) -> None:
        if k % self.every == 0:
            gc.collect(0)

    def stop(self) -> None:
        gc.enable()
        gc.unfreeze()

    def __enter__(self) -> "LoopGC":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


def warn(msg: str) -> None:
    print(f"rtctl run: warning: {msg}", file=sys.stderr)


def rt_throttle() -> tuple[int, int] | None:
    """The kernel's RT throttling: (sched_rt_runtime_us, sched_rt_period_us), runtime -1 when
    off; None where /proc does not say."""
    try:
        return tuple(int(open(f"/proc/sys/kernel/sched_rt_{n}_us").read()) for n in ("runtime", "period"))
    except (OSError, ValueError):
        return None


def fifo_priority() -> int:
    """This process's SCHED_FIFO priority (as RealtimeSettings applied it, or inherited); 0 if
    it is not SCHED_FIFO."""
    try:
        return os.sched_getparam(0).sched_priority if os.sched_getscheduler(0) == os.SCHED_FIFO else 0
    except (AttributeError, OSError):  # pragma: no cover - non-Linux
        return 0


def lockstep_throttle_warning(sched_priority: int, poll_s: float, throttle: tuple[int, int] | None) -> str | None:
    """What a lock-step loop that polls at SCHED_FIFO should be told when the kernel throttles RT
    tasks: it can use more than their share of a period, and is then stopped for the rest of it
    (a stall hundreds of times a lock-step round trip); None otherwise."""
    if sched_priority <= 0 or poll_s <= 0 or throttle is None or throttle[0] < 0:
        return None
    runtime, period = throttle
    return (f"lock-step polls the bus at SCHED_FIFO {sched_priority}, and the kernel throttles RT tasks "
            f"(kernel.sched_rt_runtime_us {runtime} of each {period} us): once this process has used that "
            f"much of a period it is stopped for the rest of it, a stall of up to {(period - runtime) / 1000:g} ms "
            "(runtime.lockstep_spin_us=0 sleeps instead of polling, at some throughput; "
            "sysctl kernel.sched_rt_runtime_us=-1 turns the kernel's safety net off)")


class RealtimeSettings:
    """Apply SCHED_FIFO, affinity, mlockall and cpu_dma_latency; keep what must stay open."""

    def __init__(self, runtime):
        self.applied: list[str] = []
        self.refused: list[str] = []
        self._dma = None
        if runtime.cpu >= 0:
            try:
                os.sched_setaffinity(0, {runtime.cpu})
                self.applied.append(f"affinity cpu {runtime.cpu}")
            except OSError as exc:
                self._refuse(f"CPU affinity {runtime.cpu} refused: {exc.strerror}")
        if runtime.sched_priority > 0:
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(runtime.sched_priority))
                self.applied.append(f"SCHED_FIFO {runtime.sched_priority}")
            except OSError as exc:
                self._refuse(f"SCHED_FIFO priority {runtime.sched_priority} refused: {exc.strerror} "
                             "(needs root or CAP_SYS_NICE / an rtprio limit, see README)")
        if runtime.mlockall:
            if _libc is None or _libc.mlockall(3) != 0:  # MCL_CURRENT | MCL_FUTURE
                err = ctypes.get_errno() if _libc is not None else 0
                self._refuse(f"mlockall refused: {os.strerror(err) if err else 'unavailable'} (raise the memlock limit)")
            else:
                self.applied.append("mlockall")
        if runtime.dma_latency:
            try:
                self._dma = open("/dev/cpu_dma_latency", "wb", buffering=0)
                self._dma.write(struct.pack("i", 0))  # held while the file is open
                self.applied.append("cpu_dma_latency 0")
            except OSError as exc:
                self._refuse(f"/dev/cpu_dma_latency refused: {exc.strerror}")

    def _refuse(self, msg: str) -> None:
        self.refused.append(msg)
        warn(msg)

    def close(self) -> None:
        if self._dma is not None:
            self._dma.close()
            self._dma = None


class SlackReceiver:
    """Takes frames off ``bus`` in the windows ``open_window(wake_ns)`` opens (from now until
    ``guard_us`` before the loop's next wake-up, on ``clock``) and calls ``handle(msg, t_s)`` for
    each, in bus order, holding ``lock`` and only inside a window; the tick holds ``lock`` too, so
    the two never interleave. ``t_s`` is when the frame was taken off the bus: its arrival, except
    for a frame that waited through a tick (then the next window's start). The lock is never held
    while recv waits (a thread descheduled in there would hold up the tick): a frame taken as a
    window closes waits for the next. A recv that raises goes to ``on_error(exc, t_s)`` the same
    way. Frames still on the bus when the loop ends are not handled. ``thread=False``: no thread,
    ``open_window`` runs the window itself (a simulated clock, whose bus's waits advance it)."""

    def __init__(self, bus, handle, guard_us: float = 100.0, on_error=None, clock=MONOTONIC,
                 thread: bool = True):
        self._recv = bus.recv
        self._handle = handle
        self._on_error = on_error           # on_error(exc, now_s): recv raised (a bus error)
        self._guard = int(guard_us * 1000)
        self._now = clock.now_ns
        self.lock = threading.Lock()
        self._window = threading.Event()
        self._end = 0
        self._stop = False
        self._pending: collections.deque = collections.deque()   # (frame or recv error, ns) to handle
        self.frames = 0                     # frames handled
        self.errors = 0                     # recv errors, and exceptions from handle (node bugs)
        self.last_error: str | None = None
        self._thread = None
        if not thread:
            return
        old = threading.stack_size(256 << 10)   # resident under mlockall: keep it small
        try:
            self._thread = threading.Thread(target=self._run, name="rtctl-rx", daemon=True)
            self._thread.start()
        finally:
            threading.stack_size(old)

    def open_window(self, wake_ns: int) -> None:
        self._end = wake_ns - self._guard
        if self._thread is None:
            self._serve(self._end)
        else:
            self._window.set()

    def _run(self) -> None:
        window = self._window
        while not self._stop:
            if not window.wait(0.1):
                continue
            window.clear()
            self._serve(self._end)

    def _serve(self, end: int) -> None:
        """One window: take frames off the bus until ``end``, handing them over in order."""
        recv, lock, clock, pending = self._recv, self.lock, self._now, self._pending
        while not self._stop:
            if pending:
                with lock:
                    if not self._handle_pending(end):
                        return              # a tick has begun or is about to: after it
            left = end - clock()
            if left <= 0:
                return
            try:                            # no lock held while recv waits
                msg = recv(left / NS)
            except Exception as exc:        # a bus error: reported in order, inside a window,
                pending.append((exc, clock()))     # and this window ends (no busy retry)
                with lock:
                    self._handle_pending(end)
                return
            if msg is not None:
                pending.append((msg, clock()))

    def _handle_pending(self, end: int) -> bool:
        """Hand what was taken off the bus to the node, in order, until ``end`` (lock held);
        False if the window closed first."""
        pending, handle, clock = self._pending, self._handle, self._now
        while pending:
            if clock() >= end:
                return False
            item, t = pending.popleft()
            try:
                if isinstance(item, BaseException):     # recv raised: the bus
                    self._note(item)
                    if self._on_error is not None:
                        self._on_error(item, t / NS)
                else:
                    self.frames += 1
                    handle(item, t / NS)
            except Exception as exc:        # a bug in the node: counted, reception goes on
                self._note(exc)
        return True

    def _note(self, exc: BaseException) -> None:
        self.errors += 1
        self.last_error = f"{type(exc).__name__}: {exc}"

    def close(self) -> None:
        self._stop = True
        self._window.set()
        if self._thread is not None:
            self._thread.join(1.0)


def run_fixed_rate(node, bus, period_s: float, duration_s: float | None, spin_us: int = 0,
                   should_stop=lambda: False, exit_on_stop: bool = False, should_rearm=lambda: False,
                   writer=None, rx_in_slack: bool = False, clock=MONOTONIC, rx_thread: bool = True) -> dict:
    """Tick ``node`` every period of ``clock`` until the duration ends, or the node has stopped
    after a stop request (or after a fault, with ``exit_on_stop``). ``writer`` (the recorder)
    gets ``open_window(next wake-up)`` at the end of each tick: it writes between ticks, never
    inside one. ``rx_in_slack``: a SlackReceiver takes frames off the bus and hands them to the
    node between ticks (the first window opens after the first tick; ``rx_thread=False``: in
    this thread, for a simulated clock); otherwise the tick drains the bus itself first. A spin
    (``spin_us``) needs a clock that moves while it is read."""
    period = int(round(period_s * NS))
    now_ns, sleep_to = clock.now_ns, clock.sleep_until_ns
    recv = bus.recv
    receive, write = node.receive, node.io.write
    spin = spin_us * 1000
    rx = SlackReceiver(bus, receive, on_error=getattr(node, "receive_failed", None), clock=clock,
                       thread=rx_thread) if rx_in_slack else None
    collector = LoopGC().start()        # no collection can start inside a tick
    start = now_ns()
    next_deadline = start + period
    end = start + int(duration_s * NS) if duration_s else None
    overruns = 0
    lateness_max = 0
    stop_seen = False
    try:
        while True:
            if spin:
                sleep_to(next_deadline - spin)
                while now_ns() < next_deadline:
                    pass
            else:
                sleep_to(next_deadline)
            wake = now_ns()
            late = wake - next_deadline
            if late > lateness_max:
                lateness_max = late
            now = wake / NS
            if not stop_seen and should_stop():
                node.request_stop()
                stop_seen = True
            if rx is not None:          # the frames were handled between ticks
                with rx.lock:
                    frames = node.update(now)
                    node.sent(now, frames, *write(frames))
            else:
                msg = recv(0.0)
                while msg is not None:  # read: everything that arrived since the last tick
                    receive(msg, now)
                    msg = recv(0.0)
                frames = node.update(now)                       # update
                node.sent(now, frames, *write(frames))    # write
            done = now_ns()
            node.record(now, late / NS, (done - wake) / NS)
            next_deadline += period
            if done > next_deadline:    # overrun: skip to the next deadline in the future
                missed = (done - next_deadline) // period + 1
                overruns += missed
                node.overruns = overruns
                next_deadline += missed * period
            elif next_deadline - done > period // 2:
                gc.collect(0)           # slack time: collect the young generation only
            if node.finished and not node.sup.operator:
                break                   # held at the last point: the run is over
            if node.stopped:
                if stop_seen or exit_on_stop or node.sup.ended:
                    break
                if should_rearm():      # before the receiver's window opens: the node is ours
                    node.rearm(now)
            if writer is not None:
                writer.open_window(next_deadline - spin)
            if rx is not None:
                rx.open_window(next_deadline - spin)
            if end is not None and done >= end:
                break
    finally:
        collector.stop()
        if rx is not None:
            rx.close()
        end_of_run(node, write, now_ns() / NS)
    stats = {"overruns": overruns, "lateness_max_s": lateness_max / NS}
    if rx is not None:
        stats["rx_frames_in_slack"] = rx.frames
        if rx.errors:
            stats["rx_errors"] = {"count": rx.errors, "last": rx.last_error}
    return stats


def run_lockstep(node, bus, period_s: float, timeout_s: float = 2.0, should_stop=lambda: False,
                 exit_on_stop: bool = False, start_timeout_s: float = 120.0, poll_s: float = 0.0,
                 writer=None, clock=MONOTONIC) -> dict:
    """One tick per Sync frame; ends after ``timeout_s`` of ``clock`` without a Sync (the
    simulator ended), whatever other traffic there is; the first Sync may take
    ``start_timeout_s``. A Sync for a tick already computed (the simulator repeats Sync 0 until
    someone answers, and a slow first tick can still be busy when the repeat arrives) is
    counted, not run: a second step of the same tick would integrate the dynamic extension
    twice. ``poll_s``: see :func:`recv_polling`. ``writer`` (a Recorder with ``inline=True``) is
    written by this loop while it waits for the simulator (:func:`recv_writing`); no collection
    runs inside a tick (:class:`LoopGC`). The round trips are timed on ``clock`` too; only the
    time from a frame's arrival is wall time (the kernel stamps frames with it)."""
    with LoopGC() as collector:
        return _lockstep(node, bus.recv, period_s, timeout_s, should_stop, exit_on_stop, start_timeout_s, poll_s,
                         writer, collector, clock)


def _lockstep(node, recv, period_s, timeout_s, should_stop, exit_on_stop, start_timeout_s, poll_s, writer,
              collector, clock) -> dict:
    now_ns = clock.now_ns
    ticks = 0
    last_k = -1
    sync_repeats = 0
    stop_seen = False
    last_sync = now_ns()
    wait = start_timeout_s
    # us per tick: from taking the frame that completed the estimate in use off the bus, and from
    # the Sync's, to the last command frame sent
    round_trip = array.array("d", bytes(8 * 200_000))
    sync_to_send = array.array("d", bytes(8 * 200_000))
    # and from that frame's arrival: the kernel's receive timestamp (SO_TIMESTAMPNS, wall clock)
    # to the wall clock after the last send; it includes the time the frame waited in the socket
    from_arrival = array.array("d", bytes(8 * 200_000))
    wall = time.time
    t_est = t_est_arrival = None
    n_rt = 0
    validator, write = node.validator, node.io.write
    # write only until the simulator's next burst begins (recv_writing): the Sync ends a burst,
    # so a valid frame after the tick is the next one's
    writing, answer_from = writer, validator.accepted
    said = False
    while True:
        # before the first Sync, wait in slices: say within 2 s that no simulator is there, and
        # see a stop request
        msg = recv_writing(recv, min(wait, 0.5) if ticks == 0 else wait, poll_s, writing)
        t_rx = now_ns()
        if ticks == 0 and not said and t_rx - last_sync > 2 * NS:
            warn(f"no Sync frame after 2 s: is a simulator (firmware-sim --mode lockstep) on this bus? "
                 f"waiting up to {start_timeout_s:g} s")
            said = True
        if should_stop() and ticks == 0:
            break
        if msg is None and ticks == 0 and t_rx - last_sync <= wait * NS:
            continue
        if msg is None or t_rx - last_sync > wait * NS:
            break
        now_guess = (node.last_sync_tick or 0) * period_s
        est = node.est
        k = node.receive(msg, now_guess)
        if node.est is not est:
            t_est, t_est_arrival = t_rx, msg.timestamp
        if writing is not None and validator.accepted != answer_from:
            writing = None              # the simulator's frames have begun: take them all, then write
        if k is None:
            continue
        if k <= last_k:
            sync_repeats += 1
            continue
        last_k = k
        last_sync = now_ns()
        wait = timeout_s
        now = k * period_s
        if not stop_seen and should_stop():
            node.request_stop()
            stop_seen = True
        t0 = now_ns()
        frames = node.update(now, sync_tick=k)
        node.sent(now, frames, *write(frames))
        t1 = now_ns()
        w1 = wall()
        node.record(now, None, (t1 - t0) / NS)
        collector.idle(ticks)           # the simulator steps now
        if ticks < len(sync_to_send):
            sync_to_send[ticks] = (t1 - t_rx) / 1000.0
            if t_est is not None:       # a tick whose estimate came in since the last tick
                round_trip[n_rt] = (t1 - t_est) / 1000.0
                from_arrival[n_rt] = (w1 - t_est_arrival) * 1e6 if t_est_arrival else float("nan")
                n_rt += 1
        t_est = None
        ticks += 1
        writing, answer_from = writer, validator.accepted
        if node.stopped and (stop_seen or exit_on_stop or node.sup.ended) or node.finished and not node.sup.operator:
            break
    return {"overruns": 0, "sync_ticks": ticks, "sync_repeats": sync_repeats, "poll_us": poll_s * 1e6,
            "round_trip_us": dict(percentiles(round_trip[:n_rt]), ticks=n_rt),
            "sync_to_send_us": percentiles(sync_to_send[:ticks]),
            "arrival_to_send_us": percentiles([x for x in from_arrival[:n_rt] if x == x])}   # no NaN: no timestamp


def end_of_run(node, write, now: float) -> None:
    """The loop is over: one last set of zero torque with Enable=0, so that nothing the law
    commanded stays applied until the drives' watchdog trips."""
    try:
        write(node.closing_frames(now))
    except Exception:   # the bus may be what ended the run
        pass


def percentiles(xs) -> dict:
    """p50, p99 and max of a sequence of numbers (None each when it is empty)."""
    xs = sorted(xs)
    if not xs:
        return {"p50": None, "p99": None, "max": None}
    return {"p50": xs[len(xs) // 2], "p99": xs[min(len(xs) - 1, int(0.99 * len(xs)))], "max": xs[-1]}
