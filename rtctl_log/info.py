"""`rtctl-log info`: what is in a log, and whether it was closed cleanly.

A clean file is read from its summary section (mcap.reader: fast, no decompression); a file
without one (writer killed) is walked chunk by chunk and reported as truncated and recovered.
A file without a summary or without message indexes (older logs) is pointed to ``reindex``.
"""
from __future__ import annotations

import json

from mcap.reader import SeekingReader

from .reader import LogFile, open_log


def add_arguments(p) -> None:
    p.add_argument("file")
    p.add_argument("--json", action="store_true", help="machine-readable output")


def run(args) -> int:
    i = info(args.file)
    print(json.dumps(i, indent=2) if args.json else format_text(i))
    return 0


def _from_summary(log: LogFile) -> bool:
    """Fill ``log`` from the summary section; False if there is none (or it is unusable)."""
    try:
        with open(log.path, "rb") as f:
            r = SeekingReader(f)
            summ = r.get_summary()
            if summ is None or summ.statistics is None:
                return False
            meta = {m.name: dict(m.metadata) for m in r.iter_metadata()}
            atts = [(a.name, a.media_type, a.data) for a in r.iter_attachments()]
    except Exception:
        return False
    from .reader import TopicInfo
    for cid, ch in summ.channels.items():
        sc = summ.schemas.get(ch.schema_id)
        log.channels[cid] = TopicInfo(ch.topic, sc.name if sc else "", ch.message_encoding,
                                      summ.statistics.channel_message_counts.get(cid, 0))
    st = summ.statistics
    log.metadata, log.attachments = meta, atts
    log.start_ns, log.end_ns = (st.message_start_time, st.message_end_time) if st.message_count else (None, None)
    log.chunks, log.truncated, log.done = st.chunk_count, False, True
    log.message_indexes = all(ci.message_index_length > 0 for ci in summ.chunk_indexes)
    return True


def info(path: str) -> dict:
    log = open_log(path)
    if not _from_summary(log):
        for _ in log.messages([]):
            pass
    log.check_ours()
    log.check_recovered()
    return {
        "file": str(path), "size_bytes": log.size, "profile": log.profile, "library": log.library,
        "truncated": log.truncated, "recovered": log.truncated, "damaged_tail": log.damaged,
        "start_ns": log.start_ns, "end_ns": log.end_ns, "duration_s": log.duration_s, "chunks": log.chunks,
        "message_indexes": log.message_indexes,
        "messages": sum(c.count for c in log.channels.values()),
        "topics": [{"topic": c.topic, "schema": c.schema, "encoding": c.encoding, "count": c.count}
                   for c in sorted(log.channels.values(), key=lambda c: c.topic)],
        "metadata": log.metadata,
        "attachments": [{"name": n, "media_type": m, "size": len(d)} for n, m, d in log.attachments],
    }


def format_text(i: dict) -> str:
    state = "TRUNCATED (no summary/footer: writer did not close it), recovered by scanning" if i["truncated"] \
        else "closed cleanly (summary and index present)"
    size = f"{i['size_bytes'] / 1e6:.1f} MB" if i["size_bytes"] >= 1e6 else f"{i['size_bytes'] / 1e3:.1f} kB"
    L = [f"{i['file']}: {size}, profile {i['profile']!r}, {state}"
         + (", incomplete last record dropped" if i["damaged_tail"] else ""),
         f"  {i['messages']} messages in {i['chunks']} chunks over {i['duration_s']:.3f} s"]
    if i["truncated"] or i["message_indexes"] is False:
        L.append("  " + ("no summary" if i["truncated"] else "no message indexes (an older log)")
                 + f": indexed readers (Foxglove, Lichtblick) refuse it; rtctl-log reindex {i['file']} rewrites it with them")
    w = max((len(t["topic"]) for t in i["topics"]), default=5)
    for t in i["topics"]:
        L.append(f"  {t['topic']:<{w}}  {t['schema']:<22} {t['count']:>10}")
    for name, md in i["metadata"].items():
        L.append(f"  metadata {name}:")
        for k, v in md.items():
            v = v if len(v) < 70 and "\n" not in v else v.replace("\n", " ")[:66] + " ..."
            L.append(f"    {k}: {v}")
    for a in i["attachments"]:
        L.append(f"  attachment {a['name']} ({a['media_type']}, {a['size']} bytes)")
    return "\n".join(L)
