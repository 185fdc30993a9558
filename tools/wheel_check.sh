#!/usr/bin/env bash
# The wheel check (issue 13, "It installs"): build the wheel, install it into a fresh venv,
# and from a directory outside the checkout run what a user and the robot run:
#   rtctl --version, python -m rtctl, rtctl scenarios, an unknown scenario (exit 2, one line),
#   rtctl sim paper --json, rtctl demo, rtctl run against firmware-sim in lock-step over
#   udp_multicast (interface-local ff11: group, hop_limit 0, a port of its own) with a scenario
#   of the user's that includes shipped files by name and a copy of the DBC given by --dbc,
#   then rtctl-log summary on the controller's flight record.
# Checks that the wheel holds the config and the DBC, the log tool, and no tools/ package.
# Usage: tools/wheel_check.sh   (PYTHON=python3.11 to choose the interpreter; KEEP=1 keeps the temp dir)
set -euo pipefail
ROOT=$(cd "$(dirname "$0")/.." && pwd)
PY=${PYTHON:-python3}
TMP=$(mktemp -d "${TMPDIR:-/tmp}/rtctl-wheel-check.XXXXXX")
pids=()
cleanup() {
  for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done
  if [ "${KEEP:-0}" = 1 ]; then echo "wheel check: kept $TMP"; else rm -rf "$TMP"; fi
}
trap cleanup EXIT
fail() { echo "wheel check: FAIL: $*" >&2; exit 1; }
step() { echo "wheel check: [$(( $(date +%s) - t0 )) s] $*"; }
t0=$(date +%s)

# 1. Build from a copy of the tree (tracked and untracked-but-not-ignored files): setuptools'
#    build/ folder in the checkout may hold stale files that would end up in the wheel.
step "building the wheel"
mkdir -p "$TMP/src" "$TMP/dist"
if git -C "$ROOT" rev-parse --git-dir >/dev/null 2>&1; then
  (cd "$ROOT" && git ls-files -z --cached --others --exclude-standard \
     | tar --null --ignore-failed-read -T - -cf - 2>/dev/null) | tar -C "$TMP/src" -xf -
else
  tar -C "$ROOT" --exclude=./.venv --exclude=./.git --exclude=./build --exclude='*.egg-info' -cf - . | tar -C "$TMP/src" -xf -
fi
# The fresh venv's pip builds the wheel (python3 itself may have no pip); meanwhile (two cores)
# it installs the wheel's dependencies, as pyproject.toml lists them.
"$PY" -m venv "$TMP/venv"
BIN=$TMP/venv/bin
"$BIN/pip" wheel -q --disable-pip-version-check --no-deps -w "$TMP/dist" "$TMP/src" >"$TMP/build.log" 2>&1 &
build=$!; pids+=($build)
"$BIN/python" -c 'import sys, tomllib; print("\n".join(tomllib.load(open(sys.argv[1], "rb"))["project"]["dependencies"]))' \
  "$TMP/src/pyproject.toml" >"$TMP/requirements.txt"
"$BIN/pip" install -q --no-compile --disable-pip-version-check -r "$TMP/requirements.txt" >"$TMP/deps.log" 2>&1 \
  || { cat "$TMP/deps.log"; fail "pip install the dependencies"; }
wait "$build" || { cat "$TMP/build.log"; fail "pip wheel"; }
WHEEL=$(ls "$TMP"/dist/rtctl-*.whl)
step "built $(basename "$WHEEL"); the dependencies are in a fresh venv"

# 2. What the wheel holds.
"$BIN/python" - "$WHEEL" <<'EOF2' || fail "wheel contents"
import sys, zipfile
names = set(zipfile.ZipFile(sys.argv[1]).namelist())
need = ["rtctl_config/atrv2.dbc", "rtctl_config/scenarios/paper.yaml", "rtctl_config/scenarios/robot.yaml",
        "rtctl_config/scenarios/faults/estop.yaml", "rtctl_config/robot/atrv2.yaml", "rtctl_config/controller/paper.yaml",
        "rtctl_config/trajectories/paper.yaml", "rtctl_config/terrain/reference.yaml",
        "rtctl_config/terrain/reference-grid.csv", "rtctl_config/sweeps/smoke.yaml", "rtctl/schemas/rtctl.Tick.json",
        "rtctl/__main__.py", "rtctl/resources.py", "rtctl_log/main.py", "firmware_sim/cli.py"]
missing = [n for n in need if n not in names]
tops = sorted({n.split("/")[0] for n in names if not n.split("/")[0].endswith(".dist-info")})
bad = [t for t in tops if t not in ("rtctl", "rtctl_config", "rtctl_log", "firmware_sim")]
if missing or bad:
    sys.exit(f"missing {missing}; unexpected top-level entries {bad}")
print(f"wheel check: {len(names)} files, top-level {tops}")
EOF2

# 3. The wheel itself (with its declared dependencies: already there, or the wheel asks for more).
"$BIN/pip" install -q --no-compile --disable-pip-version-check "$WHEEL" >"$TMP/install.log" 2>&1 \
  || { cat "$TMP/install.log"; fail "pip install the wheel"; }
mkdir -p "$TMP/elsewhere" "$TMP/etc"
cd "$TMP/elsewhere"
unset PYTHONPATH
export OPENBLAS_NUM_THREADS=1
step "installed; running from $TMP/elsewhere"

# 4. Version, python -m, the list of shipped scenarios, an unknown name.
v=$("$BIN/rtctl" --version); [ "$v" = "rtctl $("$BIN/python" -c 'import importlib.metadata as m; print(m.version("rtctl"))')" ] || fail "rtctl --version: $v"
[ "$("$BIN/python" -m rtctl --version)" = "$v" ] || fail "python -m rtctl --version"
"$BIN/rtctl" scenarios --json | "$BIN/python" -c '
import json, sys; d = json.load(sys.stdin)
assert {"paper", "robot", "faults/estop"} <= set(d["scenarios"]), d
assert "site-packages" in d["config_dir"], d["config_dir"]' || fail "rtctl scenarios --json"
rc=0; "$BIN/rtctl" sim no-such-scenario 2>"$TMP/err.txt" || rc=$?
[ "$rc" = 2 ] && [ "$(wc -l <"$TMP/err.txt")" = 1 ] && grep -q "faults/estop" "$TMP/err.txt" || fail "unknown scenario: rc $rc, $(cat "$TMP/err.txt")"
step "$v; python -m rtctl; rtctl scenarios; an unknown scenario: exit 2, one line"

# 5. In-process simulation and the demo, short.
"$BIN/rtctl" sim paper --json --set duration_s=2 --set settle_s=1 >"$TMP/sim.json" || fail "rtctl sim paper"
"$BIN/python" -c 'import json, sys; d = json.load(open(sys.argv[1])); assert d["diverged"] is False and d["ticks"] > 0, d' "$TMP/sim.json" \
  || fail "rtctl sim paper --json: $(cat "$TMP/sim.json")"
"$BIN/rtctl" demo --json --set duration_s=2 --set settle_s=1 >"$TMP/demo.json" || fail "rtctl demo"
"$BIN/python" -c 'import json, sys; d = json.load(open(sys.argv[1])); assert d["controller_fault"] == "NONE" and d["ticks"] > 0, d' "$TMP/demo.json" \
  || fail "rtctl demo --json: $(cat "$TMP/demo.json")"
# deploy/rtctl.service's /etc/rtctl/robot.yaml: the shipped robot scenario copied out of the
# package; its ../robot/atrv2.yaml etc. resolve to the shipped files by name
cp "$("$BIN/python" -c 'from rtctl.resources import scenario_file; print(scenario_file("robot"))')" "$TMP/etc/robot-shipped.yaml"
"$BIN/rtctl" sim "$TMP/etc/robot-shipped.yaml" --json --set duration_s=2 --set settle_s=1 >"$TMP/robot.json" \
  || fail "rtctl sim on the copied robot scenario"
step "rtctl sim paper, rtctl demo, rtctl sim on a copy of the shipped robot scenario"

# 6. The robot's way: a scenario of the user's that includes shipped files by name, the DBC
#    given by --dbc (a copy of the shipped one), rtctl run against firmware-sim in lock-step.
"$BIN/python" -c 'import shutil, sys; from rtctl.resources import dbc_path; shutil.copy(dbc_path(), sys.argv[1])' "$TMP/etc/robot.dbc"
cat >"$TMP/etc/robot.yaml" <<'EOF'
name: wheel-check
duration_s: 2.0
settle_s: 1.0
speed_check: warn
robot: atrv2                                           # the shipped robot/atrv2.yaml
controller: {include: paper, variant: enhanced}        # the shipped controller/paper.yaml
trajectory: ../trajectories/paper.yaml                 # no such file here: the shipped one
terrain: reference
initial: {X: 0.0, Y: 0.0, theta_deg: 10.0, vx: 0.5, vy: 0.5, w: -2.2, xi: 0.0}
EOF
# a group and a port of its own (as tests/hil.py): no other bus on this machine can be heard
read -r GROUP PORT < <("$BIN/python" -c '
import socket, uuid
s = socket.socket(socket.AF_INET6, socket.SOCK_DGRAM); s.bind(("::", 0))
print("ff11::" + ":".join(f"{x:x}" for x in uuid.uuid4().fields[1:4]), s.getsockname()[1])')
bus=(--interface udp_multicast --channel "$GROUP" --set bus.hop_limit=0 --set "bus.extra.port=$PORT" --dbc "$TMP/etc/robot.dbc")
"$BIN/rtctl" run "$TMP/etc/robot.yaml" "${bus[@]}" --sync --log ctl.mcap --json >"$TMP/ctl.json" 2>"$TMP/ctl.err" &
pids+=($!); ctl=$!
"$BIN/firmware-sim" "$TMP/etc/robot.yaml" "${bus[@]}" --mode lockstep --start-timeout 20 --log sim.mcap --json \
  >"$TMP/fw.json" 2>"$TMP/fw.err" || { cat "$TMP/fw.err"; fail "firmware-sim"; }
rc=0; wait "$ctl" || rc=$?
[ "$rc" = 0 ] || { cat "$TMP/ctl.err"; fail "rtctl run exited $rc"; }
"$BIN/python" - "$TMP/fw.json" "$TMP/ctl.json" <<'EOF' || fail "lock-step run"
import json, sys
fw = json.loads(open(sys.argv[1]).read().strip().splitlines()[-1])
ctl = json.loads(open(sys.argv[2]).read().strip().splitlines()[-1])
assert fw["ended"] == "complete" and fw["lockstep_timeouts"] == 0, fw
assert ctl["fault"] == "NONE" and ctl["rejected"] == {}, ctl
print(f"wheel check: lock-step run: {fw['ticks']} ticks, rms error {fw['rms_error_m']:.4f} m")
EOF

# 7. The log tool on the controller's record: the summary, and the DBC given is attached.
"$BIN/rtctl-log" summary ctl.mcap --json >"$TMP/summary.json" || fail "rtctl-log summary"
"$BIN/rtctl-log" info ctl.mcap --json | "$BIN/python" -c '
import json, sys; d = json.load(sys.stdin)
assert "robot.dbc" in [a["name"] for a in d["attachments"]], d["attachments"]' || fail "rtctl-log info: robot.dbc not attached"
"$BIN/python" -c 'import json, sys; d = json.load(open(sys.argv[1])); assert d, d' "$TMP/summary.json" || fail "rtctl-log summary --json"
step "rtctl-log summary ctl.mcap; robot.dbc attached"
step "OK in $(( $(date +%s) - t0 )) s"
