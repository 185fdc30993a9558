"""Benchmark: encode + decode of all frames of one controller tick, ours vs cantools.

One tick = encode TorqueCmd1..4 + CtrlStatus (what rtctl sends) and decode EstimateX/Y/Yaw/
Time + DriveStatus (what it receives). Three variants:

* ``codec``: Codec.encode / Codec.decode only (the like-for-like comparison with cantools);
* ``full``: Transmitter.tick_frames + FrameValidator.check + EstimateAssembler, the real path
  (alive counters, counter check, set assembly, SI tuples out);
* ``cantools``: db.encode_message / db.decode_message of the same frames, CRC/counter values
  passed in precomputed (cantools does no E2E), so cantools is credited with less work.

Usage: python tools/bench_codec.py [--reps 20000]
"""
from __future__ import annotations

import argparse
import gc
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rtctl.can.codec import (DEFAULT_DBC, Codec, Estimate, EstimateAssembler,  # noqa: E402
                             FrameValidator, Transmitter)

TX = ("TorqueCmd1", "TorqueCmd2", "TorqueCmd3", "TorqueCmd4", "CtrlStatus")
RX = ("EstimateX", "EstimateY", "EstimateYaw", "EstimateTime", "DriveStatus")


def measure(fn, reps: int) -> list[float]:
    clock = time.perf_counter_ns
    for _ in range(min(reps, 1000)):  # warm up
        fn()
    out = []
    gc.collect()
    gc.disable()
    try:
        for _ in range(reps):
            t0 = clock()
            fn()
            out.append((clock() - t0) / 1000.0)
    finally:
        gc.enable()
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=20000)
    ap.add_argument("--dbc", default=str(DEFAULT_DBC))
    args = ap.parse_args(argv)

    import cantools

    codec = Codec.from_dbc(args.dbc)
    db = cantools.database.load_file(args.dbc)
    tx = Transmitter(codec)
    est = Estimate(1, 12.5, 10.1234, -3.2109, 0.7854, 1.234, -0.056, 0.4321)
    rx_frames = tx.estimate_frames(est) + [tx.frame(
        "DriveStatus", (0, 0, 1, 0, 101.25, -97.5, 0, 1, 0, 0, 7))]
    tx_values = {n: v for n, v in zip(TX, [(1, 7, 12.34), (1, 7, -56.78), (1, 7, 99.995),
                                           (1, 7, -125.0), (2, 0, 7, 0)])}

    # like-for-like: codec only
    enc, dec = codec.encode, codec.decode
    tx_items = list(tx_values.items())

    def ours_codec():
        for n, v in tx_items:
            enc(n, v, 3)
        for fid, data in rx_frames:
            dec(fid, data)

    # the real path, with counters that advance every tick (a fresh validator would see
    # repeated counters if the same bytes were fed twice, so the rx frames are re-encoded
    # outside the timed region).
    validator, assembler = FrameValidator(codec), EstimateAssembler(codec)
    sender = Transmitter(codec)
    state = {"tick": 0, "rx": None}

    def prepare():
        t = state["tick"] = state["tick"] + 1
        state["rx"] = sender.estimate_frames(est._replace(seq=t, time=t * 1e-3)) + [
            sender.frame("DriveStatus", (0, 0, 1, 0, 101.25, -97.5, 0, 1, 0, 0, t & 255))]

    torques = (12.34, -56.78, 99.995, -125.0)

    def ours_full():
        tx.tick_frames(state["tick"], torques, 2)
        for fid, data in state["rx"]:
            r = validator.check(fid, data)
            if r is not None:
                assembler.feed(*r)

    # cantools: same frames, dict in / dict out
    ct_tx = []
    for n, v in tx_items:
        data = codec.encode(n, v, 3)
        d = dict(codec.as_dict(n, v), CRC=data[0], Counter=3)
        ct_tx.append((db.get_message_by_name(n), d))
    ct_rx = [(db.get_message_by_frame_id(fid), data) for fid, data in rx_frames]

    def cantools_tick():
        for m, d in ct_tx:
            m.encode(d)
        for m, data in ct_rx:
            m.decode(data)

    def ct_db_tick():  # the db-level API named in the issue
        for m, d in ct_tx:
            db.encode_message(m.frame_id, d)
        for m, data in ct_rx:
            db.decode_message(m.frame_id, data)

    # correctness sanity: ours agrees with cantools on these frames
    for m, data in ct_rx:
        ref = m.decode(data, decode_choices=False)
        name, _, vals = codec.decode(m.frame_id, data)
        assert all(abs(ref[f] - v) < 1e-9 for f, v in zip(codec.fields(name), vals)), name

    results = {}
    results["rtctl Codec encode+decode"] = measure(ours_codec, args.reps)
    full = []
    clock = time.perf_counter_ns
    gc.collect()
    gc.disable()
    try:
        for _ in range(args.reps):
            prepare()
            t0 = clock()
            ours_full()
            full.append((clock() - t0) / 1000.0)
    finally:
        gc.enable()
    results["rtctl full path (counters, validator, assembler)"] = full
    results["cantools db.encode_message/decode_message"] = measure(ct_db_tick, args.reps)
    results["cantools Message.encode/decode"] = measure(cantools_tick, args.reps)

    print(f"One tick = encode {len(TX)} frames + decode {len(RX)} frames; {args.reps} repetitions; "
          f"Python {sys.version.split()[0]}\n")
    print("| variant | median us | p99 us |")
    print("|---|---:|---:|")
    stats = {}
    for k, v in results.items():
        v.sort()
        med, p99 = statistics.median(v), v[int(0.99 * (len(v) - 1))]
        stats[k] = med
        print(f"| {k} | {med:.1f} | {p99:.1f} |")
    ours = stats["rtctl Codec encode+decode"]
    print(f"\nratio cantools db API / rtctl Codec (median): "
          f"{stats['cantools db.encode_message/decode_message'] / ours:.1f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
