"""Flight recorder: MCAP, JSON messages with JSON schemas, zstd chunks.

Why it is built this way:

* The real-time tick must never wait for the disk. ``put`` only appends a tuple to a bounded
  ``collections.deque`` (an atomic, allocation-light operation under the GIL); a writer thread
  encodes (``encode`` function, then JSON) and writes. A full queue drops the *new* record and
  counts it; the count goes into the log as ``/rtctl/stats`` records.
* Crash safety: every ``flush_interval_s`` the writer closes the current chunk and flushes the
  file to the OS (``mcap.writer.Writer.flush``), so a SIGKILL loses at most that much. The
  writer writes the header, metadata and attachments first, so they survive a crash too.
  ``close`` writes the summary and indexes; ``rtctl_log.reader`` recovers files without.
* Timestamps are the caller's: ``log_time == publish_time`` is the ``log_time_ns`` given to
  ``put`` (PlotJuggler and Foxglove read one or the other). The recorder reads its clock
  (``clock``, rtctl.clock; CLOCK_MONOTONIC unless a test passes a simulated one) only to pace
  its flushes, its windows and ``write_for``'s slices.
* JSON: ``orjson`` when installed (several times faster to encode than the stdlib, which keeps
  the writer's share of the GIL small), else the stdlib C encoder. A value that is absent (None)
  or not finite (JSON has no NaN) is left out of its message, never written as null: the
  schemas are then standard JSON Schema with one type per field, which a standard validator
  and Foxglove's parser both accept. The encoder looks for ``null`` in its output (a C search)
  and only then encodes again without the absent values.
* The writer shares the GIL with the tick: it works in batches of at most 64 records and
  sleeps in between, and compresses with the GIL released; the message indexes cost a dict
  look-up and two ``array.append`` a message (``rtctl.mcapwriter``).
* Slack-time writing: a fixed-rate loop calls ``open_window(wake_ns)`` after each tick: the
  writer may work until ``guard_us`` before the loop's next wake-up. From the first call the
  writer works only inside such a window, hands the GIL on every few records
  (``time.sleep(0)``) so that a tick waiting for it gets it at once, and outside a window waits
  on an event, not on the GIL. A writer that woke during a tick would take the GIL whenever the
  tick made a syscall (each CAN frame is one) and keep it for its whole batch, in the tick's
  compute time and wake lateness. If no window opens for ``idle_s`` (the loop ended or stalled)
  the writer writes a batch anyway, so nothing piles up.
* Lock-step (``rtctl run --sync``, ``firmware-sim --mode lockstep``): ``inline=True``, no
  writer thread. Each side waits for the other once per tick; in that time the loop itself
  writes its queue in short slices between looks at the bus (``write_for``,
  ``rtctl.loop.recv_writing``), and compresses closed chunks there too, in pieces
  (``ChunkedWriter(sliced=True)``): a chunk worker thread would wake on the other process's
  core and stall it, and a writer thread paced by windows would cost more in wake-ups, GIL
  hand-offs and sleeps than the writing itself, and take the GIL at each of the loop's
  syscalls.
* Messages go to ``rtctl.mcapwriter.ChunkedWriter``: one ``struct.pack`` a message where
  python-mcap's ``Writer.add_message`` builds records field by field (the file layout is the
  same; ``tools/bench_recorder.py`` compares them).
* Chunks: the open chunk is one bytearray, and zstandard and crc32 release the GIL while they
  work, so closing a chunk holds it only to build the chunk record around the compressed bytes
  (python-mcap's join, CRC and copies hold it per record). And every chunk costs about half a
  kB of memory until the file is closed (its index, kept for the summary), so a real-time
  writer uses large chunks (``REALTIME_CHUNK``, 128 kB) and closes a chunk (when full or on
  time) itself, only at a window's start or with ``flush_reserve_us`` of the window left; the
  ChunkedWriter's own size limit, twice that, is a backstop.

Usage (the tick hands over a flat tuple; ``encode_tick`` builds the dict in the writer)::

    rec = Recorder("run.mcap", metadata={"rtctl": {"source": "run", "rate_hz": "1000"}},
                   attachments=[("atrv2.dbc", "text/plain", dbc), terrain_attachment(mu=.5, f_r=.02)])
    tick_ch = rec.register("/rtctl/tick", encode=encode_tick)     # schema from TOPIC_SCHEMAS
    ev_ch = rec.register("/events")
    ...
    rec.put(tick_ch, now_ns, (t, k, "RUNNING", lateness, compute, ...))   # TICK_TUPLE order
    rec.put(ev_ch, now_ns, log_message(now_ns, "ERROR", "estimate stale", "controller"))
    rec.set_stats(overruns=n_overruns)
    rec.close()
"""
from __future__ import annotations

import atexit
import collections
import itertools
import json
import math
import threading
import time
from typing import Any, Callable, Iterable

from rtctl import schemas
from rtctl.clock import MONOTONIC
from rtctl.mcapwriter import ChunkedWriter

try:  # optional fast path, see module docstring
    import orjson
except ImportError:  # pragma: no cover - exercised by monkeypatching in the tests
    orjson = None

__all__ = [
    "Recorder", "TOPIC_SCHEMAS", "dumps", "stamp", "pose_message", "transform_message",
    "log_message", "path_scene_update", "robot_scene_update", "encode_tick", "encode_can",
    "encode_reject", "encode_truth", "terrain_attachment", "LOG_LEVELS", "start_time",
]

# The contract with the rest of the code: topic -> schema name.
TOPIC_SCHEMAS = {
    "/rtctl/tick": "rtctl.Tick",
    "/rtctl/stats": "rtctl.Stats",
    "/sim/truth": "rtctl.Truth",
    "/can/rx": "rtctl.CanFrame",
    "/can/tx": "rtctl.CanFrame",
    "/can/rejected": "rtctl.CanReject",
    "/events": "foxglove.Log",
    "/robot/pose": "foxglove.PoseInFrame",
    "/tf": "foxglove.FrameTransform",
    "/reference": "foxglove.SceneUpdate",
}

LOG_LEVELS = {"UNKNOWN": 0, "DEBUG": 1, "INFO": 2, "WARNING": 3, "WARN": 3, "ERROR": 4, "FATAL": 5}


# ----------------------------------------------------------------------------- JSON encoding

def _default(o: Any) -> Any:
    """numpy scalars and arrays (and other sequences) to JSON-able values."""
    if hasattr(o, "tolist"):
        return o.tolist()
    if isinstance(o, (tuple, set, frozenset)):
        return list(o)
    raise TypeError(f"not JSON serializable: {type(o).__name__}")


_ABSENT = object()


def _present(o: Any) -> Any:
    """Copy of ``o`` without its absent values: a None or a non-finite float is left out of its
    object, and so is an array holding one (JSON has no NaN, and the schemas, which Foxglove's
    parser must read, give every field one type: no null). ``_ABSENT`` if ``o`` itself is."""
    if o is None:
        return _ABSENT
    if isinstance(o, float):
        return o if math.isfinite(o) else _ABSENT
    if isinstance(o, dict):
        out = {}
        for k, v in o.items():
            v = _present(v)
            if v is not _ABSENT:
                out[k] = v
        return out
    if isinstance(o, (list, tuple)):
        items = [_present(v) for v in o]
        return _ABSENT if any(v is _ABSENT for v in items) else items
    if hasattr(o, "tolist"):
        return _present(o.tolist())
    return o


def _finite(o: Any) -> Any:
    """Copy of ``o`` with non-finite floats replaced by None (a top-level value that is absent
    itself: written as null, the only thing JSON has for it)."""
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if isinstance(o, dict):
        return {k: _finite(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_finite(v) for v in o]
    if hasattr(o, "tolist"):
        return _finite(o.tolist())
    return o


_c_encoder = json.encoder.c_make_encoder(  # the stdlib's own C encoder, built once
    None, _default, json.encoder.encode_basestring_ascii, None, ":", ",", False, False, False)


def _encode_stdlib(obj: Any) -> bytes:
    try:
        return "".join(_c_encoder(obj, 0)).encode()
    except ValueError:  # NaN or infinity somewhere (allow_nan is off): null, as orjson writes it
        return "".join(_c_encoder(_finite(obj), 0)).encode()


if orjson is not None:
    _ORJSON_OPTS = orjson.OPT_SERIALIZE_NUMPY

    def _encode(obj: Any) -> bytes:
        return orjson.dumps(obj, default=_default, option=_ORJSON_OPTS)   # NaN/inf -> null
else:  # pragma: no cover
    _encode = _encode_stdlib


def _omitting_absent(encode: Callable[[Any], bytes]) -> Callable[[Any], bytes]:
    def dumps(obj: Any) -> bytes:
        """Compact JSON bytes, absent values (None, NaN, inf) left out (``_present``)."""
        data = encode(obj)
        if b"null" in data:         # rare (a string may hold it too: then only slower)
            p = _present(obj)
            if p is not _ABSENT:
                data = encode(p)
        return data
    return dumps


dumps = _omitting_absent(_encode)
_dumps_stdlib = _omitting_absent(_encode_stdlib)


# ----------------------------------------------------------------------------- the recorder

GROUP = None   # the channel slot of a put_group record


class Recorder:
    """MCAP flight recorder; see the module docstring for the design.

    ``metadata`` maps record names to ``{str: str}`` (non-str values are converted with
    ``str``); ``attachments`` is a list of ``(name, media_type, bytes)``. ``t0_ns`` is the log
    time that ``t`` in ``/rtctl/stats`` counts from (default: the first record's). The ``rtctl``
    record gets the start's wall-clock time (``start_time``), always: a log's times are on
    CLOCK_MONOTONIC or a simulated clock, and this is what places them in the calendar.
    """

    def __init__(self, path, *, profile: str = "rtctl", metadata: dict | None = None,
                 attachments: Iterable[tuple[str, str, bytes]] = (), queue_size: int = 65536,
                 flush_interval_s: float = 0.25, threaded: bool = True, t0_ns: int | None = None,
                 stats_interval_s: float = 1.0, chunk_size: int = 4 << 20, guard_us: float = 200.0,
                 idle_s: float = 0.05, flush_reserve_us: float = 300.0, inline: bool = False,
                 clock=MONOTONIC):
        self.path = str(path)
        self._clock = clock                 # paces flushes, windows and write_for's slices
        self._file = open(self.path, "wb")
        # The writer closes chunks itself at ``chunk_size`` (at a moment of its choosing: inside
        # a window with time left); the ChunkedWriter's own size limit, twice that, is only a backstop.
        self._chunk_target = int(chunk_size)
        self._w = ChunkedWriter(self._file, chunk_size=2 * int(chunk_size), sliced=inline)
        self._w.start(profile=profile, library="rtctl.recorder")
        metadata = dict(metadata or {})
        metadata["rtctl"] = {**metadata.get("rtctl", {}), **start_time()}
        for name, data in metadata.items():
            self._w.add_metadata(name, {str(k): v if isinstance(v, str) else str(v) for k, v in data.items()})
        for name, media_type, data in attachments:
            self._w.add_attachment(create_time=t0_ns or 0, log_time=t0_ns or 0, name=name,
                                   media_type=media_type, data=bytes(data))
        self._file.flush()
        self._lock = threading.Lock()       # guards the mcap Writer (register vs writer thread)
        self._schema_ids: dict[str, int] = {}
        self._channels: list[tuple[int, Callable | None]] = []   # handle -> (mcap id, encode)
        self._q: collections.deque = collections.deque()
        self._qmax = int(queue_size)
        self._drops = itertools.count()     # next() on it is atomic: safe with many producers
        self._ndropped = 0
        self.write_errors = 0
        # called with the error text each time a chunk could not be written (disk full), by the
        # writer (its thread, or write_for: never in a tick), so that a caller can say so at once
        self.on_chunk_failed: Callable[[str], None] | None = None
        self.last_error: str | None = None
        self.queue_peak = 0
        self._extra_stats: dict = {}
        self._t0 = t0_ns
        self._t_last = 0
        self._stats_every = int(stats_interval_s * 1e9)
        self._next_stats: int | None = None
        self._flush_every = int(float(flush_interval_s) * 1e9)
        self._next_flush = clock.now_ns() + self._flush_every
        self._closed = False
        self._stats_ch = self.register("/rtctl/stats")
        self._queued = threaded or inline   # put queues; False: encode and write at once
        self._thread: threading.Thread | None = None    # the writer thread, if any
        self._window = threading.Event()    # set: a window to write in is open
        self._window_end = None             # None: not paced by a loop; else ns on the clock
        self._gate = threading.Lock()       # a window is not closed by the writer after a new one opened
        self._guard = int(guard_us * 1000)
        self._idle = float(idle_s)          # no window for this long: write anyway
        self._flush_reserve = int(flush_reserve_us * 1000)
        atexit.register(self.close)   # a forgotten close still leaves a complete file
        self._inline = inline         # the loop writes and compresses (write_for); no thread
        if threaded and not inline:
            self._stop = False
            # a small stack: with mlockall every byte of the default 8 MB would be resident
            old = threading.stack_size(1 << 20)
            try:
                self._thread = threading.Thread(target=self._run, name="rtctl-recorder", daemon=True)
                self._thread.start()
            finally:
                threading.stack_size(old)
        elif not inline:
            self.put = self._put_sync  # type: ignore[method-assign]

    # -- start-up
    def register(self, topic: str, schema_name: str | None = None, schema: dict | None = None,
                 encode: Callable[[Any], Any] | None = None) -> int:
        """Register a channel; returns the small int handle that ``put`` takes.

        ``schema_name`` defaults to the contract's (``TOPIC_SCHEMAS``) and ``schema`` to the
        bundled file of that name. ``encode`` (run in the writer thread) turns what the caller
        puts into a JSON-able dict; default: the object is already one.
        """
        schema_name = schema_name or TOPIC_SCHEMAS[topic]
        data = json.dumps(schema, separators=(",", ":")).encode() if schema is not None \
            else schemas.schema_bytes(schema_name)
        with self._lock:
            sid = self._schema_ids.get(schema_name)
            if sid is None:
                sid = self._schema_ids[schema_name] = self._w.register_schema(
                    name=schema_name, encoding="jsonschema", data=data)
            cid = self._w.register_channel(topic=topic, message_encoding="json", schema_id=sid)
            self._channels.append((cid, encode))
            return len(self._channels) - 1

    def set_stats(self, **fields) -> None:
        """Extra fields for the next ``/rtctl/stats`` records (e.g. ``overruns=3``,
        ``rejected={"bad_crc": 2}``); cumulative values, replaced on each call."""
        self._extra_stats = {**self._extra_stats, **fields}

    # -- the hot path
    def put(self, ch: int, log_time_ns: int, obj: Any) -> bool:
        """Queue one record. O(1), never blocks, never raises; False (and a counted drop)
        when the queue is full or the recorder is closed."""
        q = self._q
        if len(q) >= self._qmax:
            next(self._drops)
            return False
        q.append((ch, log_time_ns, obj))
        return True

    def write_for(self, budget_ns: int) -> bool:
        """``inline=True``: the caller (a lock-step loop, in the time it waits for the other
        side) encodes and writes queued records for about ``budget_ns`` (whole entries: a
        tick's group is ~20 us), closes the chunk when it is full or due, and compresses
        closed chunks in pieces (``ChunkedWriter.work``: at least one piece per call, so that
        a caller always short of time still gets its chunks to disk). Returns True while
        records are queued or chunks pending. No thread shares the GIL or a core with the
        loop for this: a writer thread's wake-ups, GIL hand-offs and sleeps cost the lock-step
        HIL more CPU than the writing itself, and a chunk worker took the other process's core
        (README, lock-step speed)."""
        q, w, clock = self._q, self._w, self._clock.now_ns
        end = clock() + budget_ns
        with self._lock:
            if q:
                popleft, write = q.popleft, self._write
                if len(q) > self.queue_peak:
                    self.queue_peak = len(q)
                while True:
                    write(*popleft())
                    if not q or clock() >= end:
                        break
            try:
                if self._flush_due():
                    self._flush()
                if w.pending:           # and a piece of a closed chunk, even when out of time
                    w.work(end, clock)
            except Exception as e:      # e.g. disk full: that chunk is lost, the run goes on
                self._chunk_failed(e)
        return bool(q) or w.pending

    def _chunk_failed(self, e: Exception) -> None:
        """A chunk could not be written (disk full): counted, its records lost, writing goes on."""
        self.write_errors += 1
        self.last_error = f"{type(e).__name__}: {e}"
        self._next_flush = self._clock.now_ns() + self._flush_every
        if self.on_chunk_failed is not None:
            try:
                self.on_chunk_failed(self.last_error)
            except Exception:       # noqa: BLE001 -- a failing callback must not stop the writer
                pass

    def put_group(self, log_time_ns: int, group: tuple) -> bool:
        """Queue a tick's records of several channels with one timestamp in one O(1) step:
        ``group`` is a tuple of ``(ch, obj)`` entries (one record, as ``put``) and
        ``(-1 - ch, objs)`` entries (each of the iterable ``objs`` a record of channel ``ch``),
        written in order. A full queue drops (and counts) them all."""
        if not self._queued:
            return self._put_sync(GROUP, log_time_ns, group)
        q = self._q
        if len(q) >= self._qmax:
            for ch, obj in group:
                for _ in (obj if ch < 0 else (obj,)):
                    next(self._drops)
            return False
        q.append((GROUP, log_time_ns, group))
        return True

    def _put_sync(self, ch: int, log_time_ns: int, obj: Any) -> bool:
        """``threaded=False``: encode and write now (in-process simulator, no deadline)."""
        if self._closed:
            next(self._drops)
            return False
        with self._lock:
            ok = self._write(ch, log_time_ns, obj)
            if self._flush_due():
                self._flush()
        return ok

    @property
    def backlog(self) -> int:
        """Entries queued, not yet written (a ``put`` or a whole ``put_group`` is one)."""
        return len(self._q)

    @property
    def inline(self) -> bool:
        """Made with ``inline=True``: the loop writes (``write_for``), no writer thread."""
        return self._inline

    @property
    def dropped(self) -> int:
        """Records dropped so far (queue full, or put after close)."""
        return int(repr(self._drops)[6:-1])  # "count(N)": reading without incrementing

    # -- writer side
    def _write(self, ch: int, t: int, obj: Any) -> bool:
        """Encode and write one queue entry (a record, or a put_group's records, all at ``t``);
        False if any record of it failed. The writer's hot loop: one pass, no recursion."""
        channels, add, n_ok, failed = self._channels, self._w.add_message, 0, False
        for c, o in (obj if ch is GROUP else ((ch, obj),)):
            if c < 0:                   # a put_group entry: the records ``o`` of channel -1 - c
                c, recs = -1 - c, o
            else:
                recs = (o,)
            try:
                cid, encode = channels[c]
            except (IndexError, TypeError) as e:    # not a handle from register()
                self.write_errors += 1
                self.last_error = f"{type(e).__name__}: {e}"
                failed = True
                continue
            for r in recs:
                try:
                    msg = encode(r) if encode is not None else r
                    data = _encode(msg)         # dumps, inlined: one call less a record
                    if b"null" in data:
                        data = dumps(msg)
                    add(cid, t, data, t)
                except Exception as e:  # a bad record must not kill the recorder
                    self.write_errors += 1
                    self.last_error = f"{type(e).__name__}: {e}"
                    failed = True
                    continue
                n_ok += 1
        if n_ok:
            if t > self._t_last:
                self._t_last = t
            if self._t0 is None:
                self._t0 = t
            if self._next_stats is None:
                self._next_stats = t + self._stats_every
            elif t >= self._next_stats:
                self._next_stats = t + self._stats_every
                self._write_stats()
        return not failed

    def _write_stats(self) -> None:
        t = self._t_last
        rec = {"t": (t - (self._t0 or 0)) / 1e9, "dropped_records": self.dropped,
               "write_errors": self.write_errors, "queue_peak": self.queue_peak, **self._extra_stats}
        self._w.add_message(channel_id=self._channels[self._stats_ch][0], log_time=t,
                            data=dumps(rec), publish_time=t)

    def _flush(self) -> None:
        self._w.flush()  # closes the chunk in progress; it is written and the file flushed to the OS
        # now, or (inline) once write_for has compressed it
        self._next_flush = self._clock.now_ns() + self._flush_every

    def _flush_due(self) -> bool:
        return self._w.chunk_bytes >= self._chunk_target or self._clock.now_ns() >= self._next_flush

    def open_window(self, wake_ns: int) -> None:
        """The tick is done: the writer may work until ``guard_us`` before ``wake_ns`` (on the
        recorder's clock). The first call turns on window pacing for good."""
        with self._gate:
            self._window_end = wake_ns - self._guard
            self._window.set()

    def _run(self) -> None:
        """Writer thread: drain in small batches so that the GIL is never held long, sleep
        briefly when idle (or wait for the loop's next window), flush on time. Survives I/O errors
        (counted, records lost)."""
        q, popleft, write = self._q, self._q.popleft, self._write
        window, clock, sleep = self._window, self._clock.now_ns, time.sleep
        batch = 64
        while True:
            end = self._window_end
            if end is not None:         # paced: wait for a window (no window for idle_s: the
                end = self._window_end if window.wait(self._idle) else None   # loop stalled or ended)
            n = len(q)
            if n > self.queue_peak:
                self.queue_peak = n
            try:
                if end is None:         # not paced (or no window for idle_s)
                    if n:
                        with self._lock:
                            for _ in range(min(n, batch)):
                                write(*popleft())
                    elif self._stop:
                        break
                    if self._flush_due():
                        with self._lock:
                            self._flush()
                    sleep(0.0002 if n > batch else 0.002)
                    continue
                if clock() < end - self._flush_reserve and self._flush_due():
                    with self._lock:    # first, while the window has the most time left
                        self._flush()
                k = 0
                while q and clock() < (self._window_end or 0):   # re-read: close() ends it early
                    with self._lock:
                        write(*popleft())
                    k += 1
                    if k % 4 == 0:
                        sleep(0)        # hand the GIL to a tick that is waiting for it
                if clock() < end - self._flush_reserve and self._flush_due():
                    with self._lock:
                        self._flush()
                if clock() >= end:      # this window is over: wait for the next one
                    with self._gate:
                        if self._window_end == end:
                            window.clear()
                elif not q:
                    sleep(0.0005)       # nothing to write yet; the window stays open
            except Exception as e:  # e.g. disk full: keep draining (and losing) rather than block
                self._chunk_failed(e)

    def close(self) -> None:
        """Drain the queue, write the final ``/rtctl/stats`` record, summary and index."""
        if self._closed:
            return
        atexit.unregister(self.close)
        if self._thread is not None:
            self._stop = True
            self._window_end = None     # drain at full speed: the loop has ended
            self._window.set()
            self._thread.join()
        self._closed = True
        self._qmax = 0  # later puts are refused and counted
        with self._lock:
            while self._q:  # anything put while the thread was stopping
                self._write(*self._q.popleft())
            try:
                self._write_stats()
                self._w.finish()
            finally:                    # a failed finish (disk full) raises, but closes the file
                self._file.close()

    def __enter__(self) -> "Recorder":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


REALTIME_CHUNK = 128 << 10   # chunk size for real-time writers (see the module's docstring)


def start_time() -> dict[str, str]:
    """The metadata of the start: ``start_utc`` (ISO 8601, microseconds, ``Z``),
    ``start_epoch_ns`` (the same, ns since the Unix epoch) and ``start_monotonic_ns`` (the
    CLOCK_MONOTONIC reading at that moment, the clock a real-time run's log times are on: a log
    time ``t`` of such a run is at epoch ``start_epoch_ns + t - start_monotonic_ns``). The wall
    clock is read between two monotonic readings and paired with their midpoint."""
    m0 = time.monotonic_ns()
    wall = time.time_ns()
    mono = (m0 + time.monotonic_ns()) // 2
    sec, ns = divmod(wall, 1_000_000_000)
    utc = time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(sec)) + f".{ns // 1000:06d}Z"
    return {"start_utc": utc, "start_epoch_ns": str(wall), "start_monotonic_ns": str(mono)}


# ----------------------------------------------------------------------------- message helpers

def stamp(t_ns: int) -> dict:
    """Foxglove time: ``{"sec", "nsec"}`` (both non-negative)."""
    sec, nsec = divmod(int(t_ns), 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def _quat_z(theta: float) -> dict:
    return {"x": 0.0, "y": 0.0, "z": math.sin(theta / 2.0), "w": math.cos(theta / 2.0)}


def pose_message(t_ns: int, X: float, Y: float, theta: float, frame_id: str = "world") -> dict:
    """foxglove.PoseInFrame of the robot (centre of mass G) in ``frame_id``."""
    return {"timestamp": stamp(t_ns), "frame_id": frame_id,
            "pose": {"position": {"x": X, "y": Y, "z": 0.0}, "orientation": _quat_z(theta)}}


def transform_message(t_ns: int, X: float, Y: float, theta: float, parent: str = "world",
                      child: str = "base_link") -> dict:
    """foxglove.FrameTransform parent -> child (world -> base_link at G)."""
    return {"timestamp": stamp(t_ns), "parent_frame_id": parent, "child_frame_id": child,
            "translation": {"x": X, "y": Y, "z": 0.0}, "rotation": _quat_z(theta)}


def log_message(t_ns: int, level: int | str, text: str, name: str = "rtctl", file: str = "",
                line: int = 0) -> dict:
    """foxglove.Log; ``level`` as a number (1 DEBUG .. 5 FATAL) or a name ("WARNING")."""
    if isinstance(level, str):
        level = LOG_LEVELS[level.upper()]
    return {"timestamp": stamp(t_ns), "level": int(level), "message": str(text), "name": name,
            "file": file, "line": int(line)}


_IDENT = {"position": {"x": 0.0, "y": 0.0, "z": 0.0}, "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}


def _entity(t_ns: int, frame_id: str, eid: str, frame_locked: bool = False, **prims) -> dict:
    ent = {"timestamp": stamp(t_ns), "frame_id": frame_id, "id": eid, "lifetime": {"sec": 0, "nsec": 0},
           "frame_locked": frame_locked, "metadata": []}
    for k in ("arrows", "cubes", "spheres", "cylinders", "lines", "triangles", "texts", "models"):
        ent[k] = prims.get(k, [])
    return ent


def path_scene_update(t_ns: int, points: Iterable, frame_id: str = "world", thickness: float = 0.03,
                      color=(0.1, 0.4, 1.0, 1.0), robot: tuple[float, float, float] | None = None) -> dict:
    """foxglove.SceneUpdate with the reference path as a line strip in ``frame_id``; with
    ``robot=(a, b, t)`` also the robot box (see ``robot_scene_update``)."""
    pts = [{"x": float(p[0]), "y": float(p[1]), "z": 0.0} for p in points]
    line = {"type": 0, "pose": _IDENT, "thickness": thickness, "scale_invariant": False, "points": pts,
            "color": dict(zip("rgba", map(float, color))), "colors": [], "indices": []}
    upd = {"deletions": [], "entities": [_entity(t_ns, frame_id, "reference", lines=[line])]}
    if robot is not None:
        upd["entities"] += robot_scene_update(t_ns, *robot)["entities"]
    return upd


def robot_scene_update(t_ns: int, a: float, b: float, t: float, frame_id: str = "base_link",
                       height: float = 0.4) -> dict:
    """foxglove.SceneUpdate with the robot as a box, a+b long and 2t wide, locked to
    ``frame_id`` (G is a from the front and b from the rear, so the box centre is at (a-b)/2)."""
    cube = {"pose": {"position": {"x": (a - b) / 2.0, "y": 0.0, "z": height / 2.0},
                     "orientation": _IDENT["orientation"]},
            "size": {"x": a + b, "y": 2.0 * t, "z": height}, "color": {"r": 0.9, "g": 0.5, "b": 0.1, "a": 0.7}}
    return {"deletions": [], "entities": [_entity(t_ns, frame_id, "robot", frame_locked=True, cubes=[cube])]}


# ----------------------------------------------------------------------------- encode functions
# They run in the writer thread: the tick hands over a flat tuple (cheap to build) and these
# turn it into the schema's dict.

TICK_TUPLE = ("t", "tick", "state", "wake_lateness_s", "compute_s",
              "ref.x", "ref.y", "ref.vx", "ref.vy", "ref.ax", "ref.ay", "ref.jx", "ref.jy",
              "estimate.X", "estimate.Y", "estimate.theta", "estimate.vx", "estimate.vy", "estimate.w",
              "estimate.age_s", "error.ex", "error.ey", "error.evx", "error.evy", "error.eax", "error.eay",
              "ctrl.xi", "ctrl.u1", "ctrl.u2", "ctrl.v1", "ctrl.v2", "ctrl.r1", "ctrl.r2", "ctrl.stabilizer",
              "tau_left_raw", "tau_right_raw", "motor_torque", "saturated", "anti_windup", "singular", "observer")
"""Field order of the tuple ``encode_tick`` takes (error.pos_norm is computed from ex, ey)."""


def encode_tick(s: tuple) -> dict:
    """rtctl.Tick from a ``TICK_TUPLE``-ordered tuple (None and NaN values are left out of the
    message by ``dumps``)."""
    ex, ey = s[20], s[21]
    pos = math.hypot(ex, ey) if ex is not None and ey is not None else None
    d = {"t": s[0], "tick": s[1], "state": s[2]}
    if s[3] is not None:    # absent in simulation: left out here, not by dumps' slower pass
        d["wake_lateness_s"] = s[3]
    if s[4] is not None:
        d["compute_s"] = s[4]
    d["ref"] = {"x": s[5], "y": s[6], "vx": s[7], "vy": s[8], "ax": s[9], "ay": s[10], "jx": s[11], "jy": s[12]}
    d["estimate"] = {"X": s[13], "Y": s[14], "theta": s[15], "vx": s[16], "vy": s[17], "w": s[18], "age_s": s[19]}
    d["error"] = {"ex": ex, "ey": ey, "evx": s[22], "evy": s[23], "eax": s[24], "eay": s[25], "pos_norm": pos}
    d["ctrl"] = {"xi": s[26], "u1": s[27], "u2": s[28], "v1": s[29], "v2": s[30], "r1": s[31], "r2": s[32],
                 "stabilizer": list(s[33] or ())}
    d["tau_left_raw"], d["tau_right_raw"], d["motor_torque"] = s[34], s[35], list(s[36] or (None,) * 4)
    d["saturated"], d["anti_windup"], d["singular"] = bool(s[37]), bool(s[38]), bool(s[39])
    d.update(_observer(s[40] if len(s) > 40 else None))
    return d


def _observer(obs) -> dict:
    """The enhanced variant's estimates: eps_hat of (21), then the adapted m, I, mu, f_r;
    a part that is absent is left out (not written as null)."""
    if obs is None:
        return {}
    out = {} if obs[0] is None else {"observer": {"eps1": obs[0], "eps2": obs[1]}}
    if len(obs) > 2:
        out["adaptation"] = {"m": obs[2], "I": obs[3], "mu": obs[4], "f_r": obs[5]}
    return out


def encode_can(s: tuple) -> dict:
    """rtctl.CanFrame from ``(t, id, extended, data_bytes)``."""
    data = bytes(s[3])
    return {"t": s[0], "id": s[1], "extended": bool(s[2]), "dlc": len(data), "data": data.hex().upper()}


def encode_reject(s: tuple) -> dict:
    """rtctl.CanReject from ``(t, id, extended, data_bytes, reason)``."""
    d = encode_can(s)
    d["reason"] = s[4]
    return d


TRUTH_TUPLE = ("t", "X", "Y", "theta", "vx", "vy", "w", "zx", "zy", "mu", "f_r", "applied_torque", "on_terrain")


def encode_truth(s: tuple) -> dict:
    """rtctl.Truth from a ``TRUTH_TUPLE``-ordered tuple."""
    d = dict(zip(TRUTH_TUPLE, s))
    d["applied_torque"] = list(d["applied_torque"])
    d["on_terrain"] = bool(d["on_terrain"])
    return d


def terrain_attachment(*, mu, f_r, x=None, y=None) -> tuple[str, str, bytes]:
    """The ``terrain.json`` attachment: a grid (``mu[i][j]`` at ``y[i], x[j]``) when x and y
    are given, else constant soil."""
    if x is None:
        doc = {"kind": "constant", "mu": float(mu), "f_r": float(f_r)}
    else:
        doc = {"kind": "grid", "x": list(map(float, x)), "y": list(map(float, y)),
               "mu": _default(mu) if hasattr(mu, "tolist") else mu,
               "f_r": _default(f_r) if hasattr(f_r, "tolist") else f_r}
    return ("terrain.json", "application/json", json.dumps(doc).encode())
