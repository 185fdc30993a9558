"""`rtctl-log export`: CSV per topic, or the CAN traffic as a can-utils ``candump -L`` log.

Both stream: CSV rows are written as they are read; candump lines go through a small
time-ordered heap (records of different producers can be slightly out of order in the file).
Every output is written under a temporary name beside it and moved over it only once the work
has succeeded: a wrong topic, a log without CAN, Ctrl-C leave an existing output as it was.
"""
from __future__ import annotations

import csv
import heapq
import os
import sys
from pathlib import Path

from .reader import CommandError, LogError, finish_replacing, loads, open_log, replacing

CAN_TOPICS = ("/can/rx", "/can/tx")
REORDER_NS = 5_000_000_000   # frames are emitted once 5 s older than the newest one seen


def add_arguments(p) -> None:
    p.add_argument("file")
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--csv", metavar="DIR", help="write one CSV per topic into DIR")
    g.add_argument("--candump", metavar="OUT", help="write /can/rx and /can/tx as a candump -L log (epoch time)")
    p.add_argument("--iface", default="can0", help="interface name in the candump log (default can0)")
    p.add_argument("--topics", nargs="+", metavar="TOPIC", help="only these topics (--candump: /can/rx and/or /can/tx)")


def run(args) -> int:
    if args.csv:
        for path, n in export_csv(args.file, args.csv, args.topics).items():
            print(f"{path}\t{n} rows")
    else:
        n = export_candump(args.file, args.candump, args.iface, args.topics)
        print(f"{args.candump}\t{n} frames")
    return 0


def summary_topics(path: str) -> set[str] | None:
    """The topics of a closed file, from its summary (no pass over the data); None without one."""
    from mcap.reader import SeekingReader
    try:
        with open(path, "rb") as f:
            summ = SeekingReader(f).get_summary()
    except Exception:
        return None
    return None if summ is None else {c.topic for c in summ.channels.values()}


def check_topics(path: str, asked, has) -> None:
    """``asked`` topics that ``has`` (the log's) lacks -> LogError naming the log's topics."""
    missing = [t for t in asked or () if t not in has]
    if missing:
        raise LogError(f"{path}: no topic {', '.join(missing)} in this log; it has: {', '.join(sorted(has)) or 'none'}")


def flatten(obj, prefix: str = "", out: dict | None = None) -> dict:
    """Nested dicts to dotted keys, lists to ``[i]``: {"a": {"b": [1, 2]}} -> {"a.b[0]": 1, "a.b[1]": 2}."""
    out = {} if out is None else out
    if isinstance(obj, dict):
        for k, v in obj.items():
            flatten(v, f"{prefix}.{k}" if prefix else str(k), out)
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            flatten(v, f"{prefix}[{i}]", out)
    else:
        out[prefix] = obj
    return out


def _cell(v) -> str:
    if v is None:
        return ""
    if v is True:
        return "true"
    if v is False:
        return "false"
    return str(v)


def export_csv(path: str, outdir: str, topics=None) -> dict[str, int]:
    """One CSV per topic (``/rtctl/tick`` -> ``rtctl_tick.csv``); columns ``log_time_ns`` then
    the flattened fields of the first record, any later new field appended (earlier rows are
    then padded in a final rewrite of that file only: a field left out of a record, as absent
    values are, is an empty cell). Each file is written under a temporary name and takes its
    own only once the whole pass has succeeded."""
    out = Path(outdir)
    if out.exists() and not out.is_dir():
        raise CommandError(f"--csv {outdir}: exists and is not a directory")
    log = open_log(path)
    has = summary_topics(path)
    if has is not None:         # a closed file: a wrong topic is found before any work
        check_topics(path, topics, has)
    made_dir = not out.exists()
    files: dict[str, list] = {}   # topic -> [file, writer, columns list, column set, rows, grew, path, temporary]
    ok = False
    try:
        for topic, t_ns, data in log.messages(topics):
            row = flatten(loads(data))
            f = files.get(topic)
            if f is None:
                try:
                    out.mkdir(parents=True, exist_ok=True)
                except OSError as e:
                    raise CommandError(f"cannot make {outdir}: {e.strerror or e}") from None
                fp = out / (topic.strip("/").replace("/", "_") + ".csv")
                fh, tmp = replacing(str(fp))
                cols = list(row)
                f = files[topic] = [fh, csv.writer(fh), cols, set(cols), 0, False, fp, tmp]
                f[1].writerow(["log_time_ns", *cols])
            cols, known = f[2], f[3]
            if len(row) != len(cols) or any(k not in known for k in row):
                for k in row:
                    if k not in known:
                        cols.append(k)
                        known.add(k)
                        f[5] = True
            f[1].writerow([t_ns, *(_cell(row.get(c)) for c in cols)])
            f[4] += 1
        log.check_ours()
        log.check_recovered()
        check_topics(path, topics, {c.topic for c in log.channels.values()})
        for f in files.values():
            f[0].flush()
            if f[5]:
                _pad(Path(f[7]), f[2])
        ok = True
    finally:
        for f in files.values():
            finish_replacing(f[0], f[7], str(f[6]), ok)
        if not ok and made_dir:
            try:
                out.rmdir()     # made here, and empty: as it was
            except OSError:
                pass
    return {str(f[6]): f[4] for f in files.values()}


def _pad(fp: Path, cols: list) -> None:
    """Rewrite a CSV whose column set grew: full header, short rows padded."""
    tmp = fp.with_name(fp.name + ".pad")
    with open(fp, newline="") as src, open(tmp, "w", newline="") as dst:
        r, w = csv.reader(src), csv.writer(dst)
        next(r)
        w.writerow(["log_time_ns", *cols])
        for row in r:
            w.writerow(row + [""] * (len(cols) + 1 - len(row)))
    os.replace(tmp, fp)


def candump_line(t_ns: int, iface: str, can_id: int, extended: bool, data_hex: str) -> str:
    """``(1700000000.000000) can0 123#DEADBEEF`` as ``candump -L`` writes it: seconds to ten
    digits and microseconds to six, zero-padded; extended ids with 8 hex digits."""
    sec, ns = divmod(int(t_ns), 1_000_000_000)
    ident = f"{can_id:08X}" if extended else f"{can_id:03X}"
    return f"({sec:010d}.{ns // 1000:06d}) {iface} {ident}#{data_hex.upper()}\n"


EPOCH_2000_NS = 946_684_800 * 1_000_000_000
DAY_NS = 86_400 * 1_000_000_000


def epoch_offset(log, first_ns: int) -> tuple[int, str | None]:
    """What to add to this log's times to make them epoch time, and a note when it is a guess.
    From the metadata's start (``start_epoch_ns`` with its ``start_monotonic_ns``): a log on
    CLOCK_MONOTONIC (a real-time run) maps through that pair, a log on a simulated clock
    (lock-step, ``rtctl sim``: it counts from 0 at the start) starts at the start's wall-clock
    time, a log already on epoch time stays. A log without that metadata (written before it
    was recorded): already epoch, or else placed to end at the file's modification time."""
    meta = log.rtctl_meta()
    try:
        wall = int(meta["start_epoch_ns"])
    except (KeyError, ValueError):
        wall = None
    if wall is not None:
        if abs(first_ns - wall) < DAY_NS:
            return 0, None
        try:
            mono = int(meta["start_monotonic_ns"])
        except (KeyError, ValueError):
            mono = None
        if mono is not None and first_ns >= mono - 1_000_000_000:
            return wall - mono, None
        return wall, None
    if first_ns >= EPOCH_2000_NS:
        return 0, None
    end = None
    from mcap.reader import SeekingReader
    try:
        with open(log.path, "rb") as f:
            st = SeekingReader(f).get_summary().statistics
            end = st.message_end_time if st and st.message_count else None
    except Exception:
        pass
    mtime = os.stat(log.path).st_mtime_ns
    return mtime - (end if end is not None else first_ns), (
        "no start time in the log's metadata (written before rtctl recorded it): epoch time estimated "
        "from the file's modification time")


def export_candump(path: str, out: str, iface: str = "can0", topics=None) -> int:
    """/can/rx and /can/tx (or those of ``topics``), merged in time order, as candump -L lines
    with epoch time (``epoch_offset``); returns the frame count. ``out`` is written under a
    temporary name and takes its own only once the whole log has been read and has CAN."""
    bad = [t for t in topics or () if t not in CAN_TOPICS]
    if bad:
        raise LogError(f"--candump exports {' and '.join(CAN_TOPICS)}, not {', '.join(bad)}")
    want = tuple(topics) if topics else CAN_TOPICS
    log = open_log(path)
    has = summary_topics(path)
    if has is not None:
        if topics:
            check_topics(path, topics, has)
        elif not has & set(CAN_TOPICS):
            raise LogError(f"{path}: no CAN topics ({', '.join(CAN_TOPICS)}) in this log")
    fh, tmp = replacing(out)
    heap: list = []
    n, seq, newest, offset, ok = 0, 0, 0, None, False
    try:
        for _, t_ns, data in log.messages(want):
            if offset is None:
                offset, note = epoch_offset(log, t_ns)
                if note:
                    print(f"rtctl-log: note: {note}", file=sys.stderr)
            d = loads(data)
            seq += 1
            t = t_ns + offset
            heapq.heappush(heap, (t, seq, candump_line(t, iface, d["id"], d.get("extended", False), d["data"])))
            newest = max(newest, t)
            while heap and heap[0][0] < newest - REORDER_NS:
                fh.write(heapq.heappop(heap)[2])
                n += 1
        while heap:
            fh.write(heapq.heappop(heap)[2])
            n += 1
        log.check_ours()
        log.check_recovered()
        present = {c.topic for c in log.channels.values()}
        if topics:
            check_topics(path, topics, present)
        elif not present & set(CAN_TOPICS):
            raise LogError(f"{path}: no CAN topics ({', '.join(CAN_TOPICS)}) in this log")
        ok = True
    finally:
        finish_replacing(fh, tmp, out, ok)
    return n
