"""`rtctl-log export`: CSV per topic, or the CAN traffic as a can-utils ``candump -L`` log.

Both stream: CSV rows are written as they are read; candump lines go through a small
time-ordered heap (records of different producers can be slightly out of order in the file).
"""
from __future__ import annotations

import csv
import heapq
import os
from pathlib import Path

from .reader import LogError, loads, open_log

CAN_TOPICS = ("/can/rx", "/can/tx")
REORDER_NS = 5_000_000_000   # frames are emitted once 5 s older than the newest one seen


def add_arguments(p) -> None:
    p.add_argument("file")
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--csv", metavar="DIR", help="write one CSV per topic into DIR")
    g.add_argument("--candump", metavar="OUT", help="write /can/rx and /can/tx as a candump -L log")
    p.add_argument("--iface", default="can0", help="interface name in the candump log (default can0)")
    p.add_argument("--topics", nargs="+", metavar="TOPIC", help="CSV: only these topics")


def run(args) -> int:
    if args.csv:
        for path, n in export_csv(args.file, args.csv, args.topics).items():
            print(f"{path}\t{n} rows")
    else:
        n = export_candump(args.file, args.candump, args.iface)
        print(f"{args.candump}\t{n} frames")
    return 0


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
    then padded in a final rewrite of that file only)."""
    log = open_log(path)
    out = Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    files: dict[str, tuple] = {}   # topic -> (file, writer, columns list, column index, rows, grew)
    try:
        for topic, t_ns, data in log.messages(topics):
            row = flatten(loads(data))
            f = files.get(topic)
            if f is None:
                fp = out / (topic.strip("/").replace("/", "_") + ".csv")
                fh = open(fp, "w", newline="")
                cols = list(row)
                f = files[topic] = [fh, csv.writer(fh), cols, set(cols), 0, False, fp]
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
    finally:
        for f in files.values():
            f[0].close()
    log.check_ours()
    log.check_recovered()
    result = {}
    for topic, f in files.items():
        if f[5]:
            _pad(f[6], f[2])
        result[str(f[6])] = f[4]
    return result


def _pad(fp: Path, cols: list) -> None:
    """Rewrite a CSV whose column set grew: full header, short rows padded."""
    tmp = fp.with_suffix(".csv.tmp")
    with open(fp, newline="") as src, open(tmp, "w", newline="") as dst:
        r, w = csv.reader(src), csv.writer(dst)
        next(r)
        w.writerow(["log_time_ns", *cols])
        for row in r:
            w.writerow(row + [""] * (len(cols) + 1 - len(row)))
    os.replace(tmp, fp)


def candump_line(t_ns: int, iface: str, can_id: int, extended: bool, data_hex: str) -> str:
    """``(1700000000.000000) can0 123#DEADBEEF`` (extended ids with 8 hex digits)."""
    sec, ns = divmod(int(t_ns), 1_000_000_000)
    ident = f"{can_id:08X}" if extended else f"{can_id:03X}"
    return f"({sec}.{ns // 1000:06d}) {iface} {ident}#{data_hex.upper()}\n"


def export_candump(path: str, out: str, iface: str = "can0") -> int:
    """/can/rx and /can/tx, merged in time order, as candump -L lines; returns the frame count."""
    log = open_log(path)
    heap: list = []
    n, seq, newest = 0, 0, 0
    with open(out, "w") as fh:
        for _, t_ns, data in log.messages(CAN_TOPICS):
            d = loads(data)
            seq += 1
            heapq.heappush(heap, (t_ns, seq, candump_line(t_ns, iface, d["id"], d.get("extended", False), d["data"])))
            newest = max(newest, t_ns)
            while heap and heap[0][0] < newest - REORDER_NS:
                fh.write(heapq.heappop(heap)[2])
                n += 1
        while heap:
            fh.write(heapq.heappop(heap)[2])
            n += 1
    log.check_ours()
    log.check_recovered()
    if not any(c.topic in CAN_TOPICS for c in log.channels.values()):
        raise LogError(f"{path}: no CAN topics (/can/rx, /can/tx) in this log")
    return n
