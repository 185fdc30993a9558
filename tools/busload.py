"""Bus load of the rtctl protocol on 1 Mbit/s classic CAN, from the DBC and the send rates.

Each message's ``RateGroup`` attribute in the DBC says which rate it is sent at:

* ``tick``     -- once per controller step at rate R: TorqueCmd1..4 + CtrlStatus, and Sync
                  (Sync only in lock-step HIL runs, ``--lockstep``);
* ``estimate`` -- EstimateX/Y/Yaw/Time at the estimate rate (default: R, one set per tick);
* ``drive``    -- DriveStatus at the drive-status rate (default: R, one per torque set);
* ``gps``/``sensor`` -- raw sensor frames (issue 6), at --gps-rate / --sensor-rate;
* ``event``    -- EStop, not periodic, not counted.

Frame length for a standard 11-bit data frame of DLC n: 47 + 8n bits without stuffing
(SOF, arbitration, control, CRC, delimiters, ACK, EOF and the 3-bit intermission), and in
the worst case floor((34 + 8n - 1) / 4) more stuff bits (stuffing covers SOF..CRC, 34 + 8n
bits, one stuff bit per 4 bits at worst): 111 and 135 bits for n = 8.

Usage: python tools/busload.py [--rates 100 200 500 1000] [--estimate-rate HZ] ...
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rtctl.can.codec import DEFAULT_DBC, Codec  # noqa: E402


def frame_bits(dlc: int, stuffed: bool = True) -> int:
    """Bits on the wire for a classic standard-ID data frame incl. the 3-bit intermission."""
    bits = 47 + 8 * dlc
    return bits + (34 + 8 * dlc - 1) // 4 if stuffed else bits


def group_frames(codec: Codec) -> dict[str, list[int]]:
    """RateGroup -> DLCs of its messages."""
    out: dict[str, list[int]] = {}
    for m in codec.messages.values():
        out.setdefault(m.rate_group or "event", []).append(m.length)
    return out


def load_rows(codec: Codec, rates, *, lockstep: bool, estimate_rate, drive_rate,
              gps_rate: float, sensor_rate: float, bitrate: int = 1_000_000):
    groups = group_frames(codec)
    sync_dlc = codec.spec("Sync").length
    rows = []
    for r in rates:
        hz = {"tick": r, "estimate": estimate_rate or r, "drive": drive_rate or r,
              "gps": gps_rate, "sensor": sensor_rate, "event": 0.0}
        per_group = {}
        for g, dlcs in groups.items():
            if g == "tick" and not lockstep:
                dlcs = list(dlcs)
                dlcs.remove(sync_dlc)  # the Sync frame exists only in lock-step runs
            per_group[g] = (len(dlcs) * hz[g], sum(frame_bits(d) for d in dlcs) * hz[g],
                            sum(frame_bits(d, False) for d in dlcs) * hz[g])
        fps = sum(v[0] for v in per_group.values())
        worst = sum(v[1] for v in per_group.values())
        nominal = sum(v[2] for v in per_group.values())
        rows.append((r, per_group, fps, 100.0 * nominal / bitrate, 100.0 * worst / bitrate))
    return rows


def table(rows, title: str) -> str:
    lines = [f"**{title}**", "",
             "| controller rate | tick frames/s | estimate frames/s | drive frames/s | sensor frames/s | "
             "total frames/s | load, no stuffing | load, worst-case stuffing |",
             "|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r, g, fps, nom, worst in rows:
        sens = g.get("gps", (0,))[0] + g.get("sensor", (0,))[0]
        flag = " (over capacity)" if worst > 100 else ""
        lines.append(f"| {r:g} Hz | {g['tick'][0]:g} | {g['estimate'][0]:g} | {g['drive'][0]:g} | "
                     f"{sens:g} | {fps:g} | {nom:.1f} % | {worst:.1f} %{flag} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dbc", default=str(DEFAULT_DBC))
    ap.add_argument("--rates", type=float, nargs="+", default=[100, 200, 500, 1000])
    ap.add_argument("--estimate-rate", type=float, default=None,
                    help="Hz; default: the controller rate (one estimate set per tick)")
    ap.add_argument("--drive-rate", type=float, default=None,
                    help="Hz; default: the controller rate (one DriveStatus per torque set)")
    ap.add_argument("--gps-rate", type=float, default=0.0, help="Hz of a GPS fix (2 frames); default 0")
    ap.add_argument("--sensor-rate", type=float, default=0.0,
                    help="Hz of a gyro + wheel-speed sample (3 frames); default 0")
    ap.add_argument("--lockstep", action="store_true", help="count the Sync frame each tick")
    ap.add_argument("--bitrate", type=int, default=1_000_000)
    ap.add_argument("--robot-table", action="store_true",
                    help="also print the on-robot case: estimates 100 Hz, GPS 10 Hz, sensors 100 Hz, no Sync")
    args = ap.parse_args(argv)
    codec = Codec.from_dbc(args.dbc)
    print(f"Classic CAN, {args.bitrate / 1e6:g} Mbit/s, 11-bit IDs, DLC 8: {frame_bits(8, False)} bits "
          f"per frame, {frame_bits(8)} with worst-case stuffing.\n")
    rows = load_rows(codec, args.rates, lockstep=args.lockstep, estimate_rate=args.estimate_rate,
                     drive_rate=args.drive_rate, gps_rate=args.gps_rate, sensor_rate=args.sensor_rate,
                     bitrate=args.bitrate)
    est = f"{args.estimate_rate:g} Hz" if args.estimate_rate else "R"
    drv = f"{args.drive_rate:g} Hz" if args.drive_rate else "R"
    print(table(rows, f"{'Lock-step (Sync each tick), ' if args.lockstep else ''}4 torque + 1 status per "
                      f"tick at R, estimates (4 frames) at {est}, DriveStatus at {drv}"))
    if args.robot_table:
        rows = load_rows(codec, args.rates, lockstep=False, estimate_rate=100.0, drive_rate=None,
                         gps_rate=10.0, sensor_rate=100.0, bitrate=args.bitrate)
        print()
        print(table(rows, "On the robot: 4 torque + 1 status at R, DriveStatus at R, estimates at 100 Hz, "
                          "GPS 10 Hz, gyro + wheel speeds 100 Hz"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
