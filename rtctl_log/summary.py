"""`rtctl-log summary`: tracking, torques, timing, events, CAN and drops of one log.

One streaming pass: tick fields go into float64 columns (the only per-tick memory), everything
else is counted on the way; JSON decoding of the ticks is the cost, so only ticks, stats,
events, rejects and truth are decoded (CAN frames are only counted).
"""
from __future__ import annotations

import json
import math
from array import array

import numpy as np

from .reader import Columns, LogError, LogFile, loads, open_log

NAN = float("nan")
LEVELS = {0: "UNKNOWN", 1: "DEBUG", 2: "INFO", 3: "WARNING", 4: "ERROR", 5: "FATAL"}
BITS_PER_FRAME = 135      # 8-byte standard frame after worst-case bit stuffing (docs/can-here.md)
BUS_BITRATE = 1_000_000
TICK_COLS = ("t", "tick", "wake", "compute", "rx", "ry", "pos", "m0", "m1", "m2", "m3", "sat", "aw")
TOPICS = ("/rtctl/tick", "/rtctl/stats", "/events", "/can/rejected", "/sim/truth")


# the states in which the law runs: tracking is measured over their ticks only (the others carry
# the idle output's zeros)
LAW_STATES = ("RUNNING", "HOLDING")

def add_arguments(p) -> None:
    p.add_argument("file")
    p.add_argument("--truth", metavar="SIMLOG", help="simulator log with /sim/truth: track the true point D (zx, zy), "
                   "interpolated at the ticks' log times (used automatically if FILE has /sim/truth)")
    p.add_argument("--settle", type=float, metavar="S", help="transient excluded from RMS/max, s (default: metadata settle_s, else 10)")
    p.add_argument("--threshold", type=float, default=0.05, metavar="M", help="settling band of the position error, m (default 0.05)")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.add_argument("--progress", action="store_true", help="show a progress bar on stderr")


def run(args) -> int:
    s = summarize(args.file, truth=args.truth, settle=args.settle, threshold=args.threshold,
                  progress=True if args.progress else None)
    print(json.dumps(s, indent=2) if args.json else format_text(s))
    return 0


# ----------------------------------------------------------------------------- the pass

def _collect(log: LogFile):
    cols = Columns(TICK_COLS)
    (a_t, a_k, a_wake, a_comp, a_rx, a_ry, a_pos, a_m0, a_m1, a_m2, a_m3, a_sat, a_aw) = cols.append
    lt = array("q")
    truth = Columns(("zx", "zy"))
    truth_lt = array("q")
    a_zx, a_zy = truth.append
    stats, events, rejects, states = None, [], {}, []
    prev_state = None
    by_state: dict = {}
    for topic, t_ns, data in log.messages(TOPICS):
        d = loads(data)
        if topic == "/rtctl/tick":
            lt.append(t_ns)
            a_t(d["t"])
            a_k(d["tick"])
            v = d.get("wake_lateness_s")
            a_wake(NAN if v is None else v)
            v = d.get("compute_s")
            a_comp(NAN if v is None else v)
            r = d.get("ref")
            if r and d.get("state") in LAW_STATES:
                v = r.get("x"); a_rx(NAN if v is None else v)
                v = r.get("y"); a_ry(NAN if v is None else v)
            else:
                a_rx(NAN); a_ry(NAN)
            e = d.get("error")
            v = e.get("pos_norm") if e else None
            st = d.get("state")
            # a tick without the law (waiting, stopping, stopped) carries zeros: not tracking
            a_pos(NAN if v is None or st not in LAW_STATES else v)
            m = d.get("motor_torque") or (None, None, None, None)
            v = m[0]; a_m0(NAN if v is None else v)
            v = m[1]; a_m1(NAN if v is None else v)
            v = m[2]; a_m2(NAN if v is None else v)
            v = m[3]; a_m3(NAN if v is None else v)
            a_sat(1.0 if d.get("saturated") else 0.0)
            a_aw(1.0 if d.get("anti_windup") else 0.0)
            by_state[st] = by_state.get(st, 0) + 1
            if st != prev_state:
                states.append({"t_ns": t_ns, "from": prev_state, "to": st})
                prev_state = st
        elif topic == "/sim/truth":
            truth_lt.append(t_ns)
            v = d.get("zx"); a_zx(NAN if v is None else v)
            v = d.get("zy"); a_zy(NAN if v is None else v)
        elif topic == "/events":
            events.append((t_ns, d))
        elif topic == "/rtctl/stats":
            stats = d
        elif topic == "/can/rejected":
            reason = d.get("reason", "?")
            rejects[reason] = rejects.get(reason, 0) + 1
    ticks = cols.arrays()
    ticks["lt"] = np.frombuffer(lt, dtype=np.int64) if len(lt) else np.zeros(0, np.int64)
    tr = truth.arrays()
    tr["lt"] = np.frombuffer(truth_lt, dtype=np.int64) if len(truth_lt) else np.zeros(0, np.int64)
    return ticks, tr, stats, events, rejects, states, by_state


def _truth_only(path: str, progress) -> dict:
    log = open_log(path, progress)
    lt, cols = array("q"), Columns(("zx", "zy"))
    a_zx, a_zy = cols.append
    for _, t_ns, data in log.messages(["/sim/truth"]):
        d = loads(data)
        lt.append(t_ns)
        v = d.get("zx"); a_zx(NAN if v is None else v)
        v = d.get("zy"); a_zy(NAN if v is None else v)
    log.check_ours()
    log.check_recovered()
    if not len(lt):
        raise LogError(f"{path}: no /sim/truth records")
    out = cols.arrays()
    out["lt"] = np.frombuffer(lt, dtype=np.int64)
    return out


# ----------------------------------------------------------------------------- metrics

def _f(x) -> float | None:
    """JSON-safe float (NaN -> None)."""
    return None if x is None or not math.isfinite(x) else float(x)


def tracking(t: np.ndarray, e: np.ndarray, settle: float, threshold: float) -> dict:
    """RMS and max of the position error after ``settle`` s, settling time (first time after
    which the error stays below ``threshold``; None if it ends above) and final error."""
    ok = np.isfinite(e)
    tt, ee = t[ok], e[ok]
    out = {"n": int(ee.size), "settle_s": settle, "threshold_m": threshold,
           "rms_m": None, "max_m": None, "settling_time_s": None, "final_m": None}
    if not ee.size:
        return out
    after = ee[tt >= settle]
    if after.size:
        out["rms_m"] = float(np.sqrt(np.mean(after * after)))
        out["max_m"] = float(after.max())
    above = np.flatnonzero(ee >= threshold)
    if not above.size:
        out["settling_time_s"] = float(tt[0])
    elif above[-1] < ee.size - 1:
        out["settling_time_s"] = float(tt[above[-1] + 1])
    out["final_m"] = float(ee[-1])
    return out


def percentiles(x: np.ndarray) -> dict | None:
    x = x[np.isfinite(x)]
    if not x.size:
        return None
    p50, p99, p999 = np.percentile(x, [50, 99, 99.9])
    return {"n": int(x.size), "p50": float(p50), "p99": float(p99), "p99_9": float(p999), "max": float(x.max())}


def summarize(path: str, truth: str | None = None, settle: float | None = None, threshold: float = 0.05,
              progress: bool | None = None) -> dict:
    """The summary of one log as a JSON-able dict (SI units: m, s, N m)."""
    log = open_log(path, progress)
    ticks, tr, stats, events, rejects, states, by_state = _collect(log)
    log.check_ours()
    log.check_recovered()
    meta = log.rtctl_meta()
    if settle is None:
        try:
            settle = float(meta.get("settle_s", 10.0))
        except ValueError:
            settle = 10.0
    n = int(ticks["t"].size)
    t = ticks["t"]
    s: dict = {"file": str(path), "source": meta.get("source"), "scenario": meta.get("scenario"),
               "truncated": log.truncated, "duration_s": log.duration_s, "ticks": n}
    if n > 1:
        s["rate_hz"] = (n - 1) / (t[-1] - t[0]) if t[-1] > t[0] else None
        k = ticks["tick"]
        s["missing_ticks"] = int(k[-1] - k[0] + 1 - n)
    else:
        s["rate_hz"], s["missing_ticks"] = None, 0
    s["tracking"] = tracking(t, ticks["pos"], settle, threshold)
    if truth is not None:
        tr = _truth_only(truth, progress)
    s["tracking_truth"] = None
    if tr["lt"].size and n:
        lt = ticks["lt"]
        inside = (lt >= tr["lt"][0]) & (lt <= tr["lt"][-1])
        zx = np.interp(lt, tr["lt"], tr["zx"])
        zy = np.interp(lt, tr["lt"], tr["zy"])
        e = np.where(inside, np.hypot(ticks["rx"] - zx, ticks["ry"] - zy), np.nan)
        s["tracking_truth"] = tracking(t, e, settle, threshold)
        s["tracking_truth"]["truth"] = truth or str(path)
    motors = np.vstack([ticks[f"m{i}"] for i in range(4)]) if n else np.zeros((4, 0))
    s["torque"] = {
        "peak_abs_nm": [_f(np.nanmax(np.abs(m))) if np.isfinite(m).any() else None for m in motors],
        "saturated_fraction": float(ticks["sat"].mean()) if n else None,
        "anti_windup_fraction": float(ticks["aw"].mean()) if n else None,
    }
    s["timing"] = {"wake_lateness_s": percentiles(ticks["wake"]), "compute_s": percentiles(ticks["compute"]),
                   "overruns": (stats or {}).get("overruns")}
    by_level: dict[str, int] = {}
    faults = []
    t0 = ticks["lt"][0] if n else (log.start_ns or 0)
    for t_ns, e in events:
        lvl = LEVELS.get(e.get("level"), str(e.get("level")))
        by_level[lvl] = by_level.get(lvl, 0) + 1
        if (e.get("level") or 0) >= 4:
            faults.append({"t": (t_ns - t0) / 1e9, "level": lvl, "name": e.get("name"), "message": e.get("message")})
    # one time base for every event: seconds of the log's clock since the first tick
    for c in states:
        c["t"] = (c.pop("t_ns") - t0) / 1e9
    stop = next((c for c in states if c["to"] in ("FAULT", "STOPPED")), None)
    s["stop"] = None if stop is None else {
        "t": stop["t"], "state": stop["to"],
        "reason": next((f["message"] for f in faults if abs(f["t"] - stop["t"]) < 1e-3), None)
        or next((e.get("message") for t_ns, e in events if "-> FAULT" in (e.get("message") or "")
                 or "-> STOPPED" in (e.get("message") or "")), None)}
    s["events"] = {"by_level": by_level, "faults": faults, "state_changes": states,
                   "ticks_by_state": by_state}
    counts = log.topic_counts()
    rx, tx = counts.get("/can/rx", 0), counts.get("/can/tx", 0)
    dur = log.duration_s
    s["can"] = {"rx": rx, "tx": tx, "rejected": rejects,
                "rejected_stats": (stats or {}).get("rejected"),
                "bus_load_pct": 100.0 * (rx + tx) * BITS_PER_FRAME / dur / BUS_BITRATE if dur > 0 else None}
    s["log"] = {"dropped_records": (stats or {}).get("dropped_records"), "stats_seen": stats is not None,
                "truncated": log.truncated, "damaged_tail": log.damaged, "topics": counts}
    return s


# ----------------------------------------------------------------------------- text

def _us(p: dict | None) -> str:
    if not p:
        return "n/a"
    return "p50 {:.0f} us  p99 {:.0f} us  p99.9 {:.0f} us  max {:.0f} us  (n={})".format(
        p["p50"] * 1e6, p["p99"] * 1e6, p["p99_9"] * 1e6, p["max"] * 1e6, p["n"])


def _mm(x) -> str:
    return "n/a" if x is None else f"{x * 1000:.2f} mm"


def _track_line(tr: dict) -> str:
    st = tr["settling_time_s"]
    return (f"RMS {_mm(tr['rms_m'])}, max {_mm(tr['max_m'])} after {tr['settle_s']:g} s; settles below "
            f"{tr['threshold_m'] * 100:g} cm at {'never' if st is None else f'{st:.2f} s'}; final {_mm(tr['final_m'])}")


def format_text(s: dict) -> str:
    L = [f"{s['file']}: {s['source'] or '?'} {s['scenario'] or ''}".rstrip(),
         f"  duration {s['duration_s']:.2f} s, {s['ticks']} ticks"
         + (f" at {s['rate_hz']:.1f} Hz" if s["rate_hz"] else "")
         + (f", {s['missing_ticks']} missing" if s["missing_ticks"] else "")
         + (" [TRUNCATED, recovered]" if s["truncated"] else "")]
    L.append("  tracking (estimate): " + _track_line(s["tracking"]) + " (over the ticks the law ran)")
    if s.get("stop"):
        st = s["stop"]
        L.append(f"  stopped: {st['state']} at {st['t']:.3f} s" + (f": {st['reason']}" if st["reason"] else ""))
    if s["tracking_truth"]:
        L.append("  tracking (truth):    " + _track_line(s["tracking_truth"]))
    tq = s["torque"]
    peaks = ", ".join("n/a" if p is None else f"{p:.1f}" for p in tq["peak_abs_nm"])
    sat = tq["saturated_fraction"]
    L.append(f"  torque: peak |tau| per motor (FL, FR, RR, RL) [{peaks}] N m; saturated "
             + ("n/a" if sat is None else f"{sat * 100:.2f} % of ticks"))
    tm = s["timing"]
    L.append(f"  wake lateness: {_us(tm['wake_lateness_s'])}")
    L.append(f"  compute:       {_us(tm['compute_s'])}")
    if tm["overruns"] is not None:
        L.append(f"  overruns: {tm['overruns']}")
    ev = s["events"]
    L.append("  events: " + (", ".join(f"{k} {v}" for k, v in ev["by_level"].items()) or "none"))
    for f in ev["faults"]:
        L.append(f"    {f['t']:9.3f} s {f['level']:7s} {f['name']}: {f['message']}")
    for c in ev["state_changes"]:
        L.append(f"    {c['t']:9.3f} s state {c['from']} -> {c['to']}")
    c = s["can"]
    L.append(f"  CAN: rx {c['rx']}, tx {c['tx']}, bus load "
             + ("n/a" if c["bus_load_pct"] is None else f"{c['bus_load_pct']:.1f} %")
             + "; rejected " + (", ".join(f"{k} {v}" for k, v in c["rejected"].items()) or "none"))
    lg = s["log"]
    L.append(f"  recorder: dropped {lg['dropped_records'] if lg['stats_seen'] else 'unknown (no stats record)'}")
    return "\n".join(L)
