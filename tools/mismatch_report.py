"""The robot-mismatch sweep against issue 12's aims, from its results.json.

    python tools/mismatch_report.py sweep-robot-mismatch/results.json [--check]

The aims (the enhanced variant; the error of D after settle_s, every seed):
  delay up to 60 ms:   no divergence, no failed run, RMS <= 5 cm, max <= 15 cm;
  delay up to 150 ms:  no divergence, no failed run, RMS <= 10 cm.
Prints, per variant and delay band, the points, diverged, failed, worst RMS, worst max and how many
miss the band's aim (both variants, the aim is the enhanced variant's), the enhanced variant's
misses per scenario and its worst points with the command that reproduces each, the paired
comparison when every draw ran both variants (cross), and the CPU time per run. --check: exit 1
when an enhanced point misses its aim.
"""
from __future__ import annotations

import argparse
import json
import math
import shlex
import sys

# (upper delay edge in s, RMS limit in m, max limit in m or None); a band is (previous edge, edge]
AIMS = ((0.06, 0.05, 0.15), (0.15, 0.10, None))


def _v(row: dict, key: str) -> float:
    """A summary value; a failed run (no summary) counts as infinitely bad."""
    v = row.get(key)
    return math.inf if v is None else v


def band_of(delay: float) -> int | None:
    for i, (edge, _, _) in enumerate(AIMS):
        if delay <= edge + 1e-12:
            return i
    return None


def band_name(i: int) -> str:
    lo = 0.0 if i == 0 else AIMS[i - 1][0]
    return f"{'[' if i == 0 else '('}{lo * 1000:.0f}, {AIMS[i][0] * 1000:.0f}] ms"


def misses(row: dict) -> str | None:
    """Why a point misses its band's aim, or None."""
    i = band_of(row["delay_s"])
    if i is None:
        return f"delay {row['delay_s']} s beyond the aims' {AIMS[-1][0]} s"
    _, rms_lim, max_lim = AIMS[i]
    if row.get("error"):
        return "failed: " + row["error"]
    if row["diverged"]:
        return "diverged"
    why = []
    if not row["rms_error_m"] <= rms_lim:
        why.append(f"RMS {row['rms_error_m']:.3f} > {rms_lim} m")
    if max_lim is not None and not row["max_error_m"] <= max_lim:
        why.append(f"max {row['max_error_m']:.3f} > {max_lim} m")
    return ", ".join(why) or None


def _worst(rows, key):
    ok = [r[key] for r in rows if not r.get("error") and not r.get("diverged")]
    return f"{max(ok):.3f}" if ok else "-"


def _mean(values) -> float:
    vs = [v for v in values if v is not None and not (isinstance(v, float) and math.isnan(v))]
    return sum(vs) / len(vs) if vs else math.nan


def reproduce(row: dict) -> str:
    return "rtctl sim " + shlex.quote(row.get("scenario_file") or "SCENARIO") + "".join(
        f" --set {shlex.quote(o)}" for o in row.get("overrides") or ())


def report(doc: dict, worst: int = 5) -> tuple[str, int]:
    """The report's text and the number of enhanced points that miss their aim."""
    rows = doc["rows"]
    variants = list(dict.fromkeys(r.get("variant", "?") for r in rows))
    out = [f"# {doc.get('name', 'sweep')}: {len(rows)} runs"
           + (f", {len({r['draw'] for r in rows})} draws" if rows and rows[0].get("draw") is not None else ""), "",
           "| variant | delay | points | diverged | failed | worst RMS (m) | worst max (m) | over the aim | mean torque >0.5 Hz (N m) |",
           "|---|---|---:|---:|---:|---:|---:|---:|---:|"]
    for v in variants:
        for i in range(len(AIMS)):
            rs = [r for r in rows if r.get("variant", "?") == v and band_of(r["delay_s"]) == i]
            if not rs:
                continue
            out.append(f"| {v} | {band_name(i)} | {len(rs)} | {sum(1 for r in rs if not r.get('error') and r.get('diverged'))} "
                       f"| {sum(1 for r in rs if r.get('error'))} | {_worst(rs, 'rms_error_m')} | {_worst(rs, 'max_error_m')} "
                       f"| {sum(1 for r in rs if misses(r))} | {_mean(r.get('torque_hp_rms_nm') for r in rs if not r.get('diverged')):.1f} |")
    beyond = [r for r in rows if band_of(r["delay_s"]) is None]
    if beyond:
        out.append(f"\n{len(beyond)} run(s) with a delay beyond {AIMS[-1][0]} s (no aim).")
    aims = "; ".join(f"{band_name(i)}: RMS <= {rl} m" + (f", max <= {ml} m" if ml else "") for i, (_, rl, ml) in enumerate(AIMS))
    out += ["", f"Aims (enhanced; no divergence, no failed run): {aims}."]
    enh = [r for r in rows if r.get("variant") == "enhanced"]
    bad = [r for r in enh if misses(r)]
    out.append(f"Enhanced: {len(bad)} of {len(enh)} points miss the aim.")
    if "scenario" in (rows[0] if rows else {}):
        per = {}
        for r in enh:
            per.setdefault(r["scenario"], [0, 0])
            per[r["scenario"]][0] += 1
            per[r["scenario"]][1] += bool(misses(r))
        out.append("Per scenario (enhanced, misses / points): " + ", ".join(f"{k} {m}/{n}" for k, (n, m) in per.items()) + ".")
    if enh:
        def badness(r):     # diverged and failed first, then the RMS over its band's limit
            i = band_of(r["delay_s"])
            return (bool(r.get("diverged") or r.get("error")), _v(r, "rms_error_m") / AIMS[i][1] if i is not None else 0.0)
        out += ["", "Worst enhanced points (diverged and failed first, then by RMS over the band's limit):"]
        for r in sorted(enh, key=badness, reverse=True)[:worst]:
            why = misses(r)
            out.append(f"- index {r['index']} ({r.get('scenario', '?')}, delay {r['delay_s'] * 1000:.0f} ms): RMS {_v(r, 'rms_error_m'):.3f} m, "
                       f"max {_v(r, 'max_error_m'):.3f} m{'; misses: ' + why if why else ''}\n  {reproduce(r)}")
    if rows and rows[0].get("draw") is not None and {"paper", "enhanced"} <= set(variants):
        pairs: dict = {}
        for r in rows:
            pairs.setdefault(r["draw"], {})[r["variant"]] = r
        both = [p for p in pairs.values() if {"paper", "enhanced"} <= set(p)]
    else:
        both = []
    if both:
        better = sum(1 for p in both if _v(p["enhanced"], "rms_error_m") < _v(p["paper"], "rms_error_m"))
        paper_div = sum(1 for p in both if p["paper"].get("diverged") and not (p["enhanced"].get("diverged") or p["enhanced"].get("error")))
        out += ["", f"Paired (the same sampled point): the enhanced RMS is lower in {better} of {len(both)} draws; "
                    f"the paper variant diverges where the enhanced does not in {paper_div}."]
    cpu = {v: [r["cpu_s"] for r in rows if r.get("variant", "?") == v and r.get("cpu_s") is not None] for v in variants}
    if any(cpu.values()):
        total = sum(sum(c) for c in cpu.values())
        out += ["", "CPU per run: " + ", ".join(f"{v} {_mean(c):.2f} s" for v, c in cpu.items() if c)
                + f"; {total:.0f} s in all" + (f", the sweep took {doc['wall_s']:.0f} s wall" if doc.get("wall_s") else "") + "."]
    return "\n".join(out) + "\n", len(bad)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("results", help="results.json written by `rtctl sweep config/sweeps/robot-mismatch.yaml`")
    ap.add_argument("--worst", type=int, default=5, help="how many of the worst enhanced points to list")
    ap.add_argument("--check", action="store_true", help="exit 1 when an enhanced point misses its aim")
    args = ap.parse_args(argv)
    with open(args.results) as f:
        doc = json.load(f)
    text, n_bad = report(doc, args.worst)
    sys.stdout.write(text)
    return 1 if args.check and n_bad else 0


if __name__ == "__main__":
    sys.exit(main())
