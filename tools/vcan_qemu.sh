#!/usr/bin/env bash
# tools/vcan_qemu.sh -- run one command on a real SocketCAN vcan0, inside a VM.
#
# This machine's kernel has no CAN support.  The script boots Debian's stock
# kernel (which has CAN as modules) under QEMU, software emulation, with THIS
# machine's root filesystem shared read-only over 9p, creates vcan0, and runs
# the command in a chroot of the host filesystem -- same Python, same project
# virtualenv (absolute paths work unchanged), same can-utils.
#
# Usage:
#   tools/vcan_qemu.sh [OPTIONS] [--] CMD [ARGS...]
#
#   cd /work/main        # or any clone with its own .venv, e.g. /tmp/clone
#   tools/vcan_qemu.sh .venv/bin/python -m pytest -q -p no:cacheprovider -m vcan tests/
#   tools/vcan_qemu.sh -- ip -details link show vcan0
#   tools/vcan_qemu.sh --share "$PWD/out" -- .venv/bin/python tools/x.py --out out/
#
# What the command sees:
#   * cwd = the directory the script was invoked from (the project dir);
#   * the whole host filesystem at /, READ-ONLY (9p); writable tmpfs (in RAM,
#     lost at the end) on /tmp, /var/tmp, /dev/shm.  HOME=TMPDIR=/tmp.  A
#     project dir under /tmp stays visible (re-bound over the tmpfs, read-only);
#   * vcan0 up (txqueuelen 1000, CAN FD capable, mtu 72) and lo up; modules
#     can, can-raw, can-bcm, can-dev, vcan (plus RTCTL_VCAN_EXTRA_MODULES,
#     e.g. "can-isotp can-gw vxcan");
#   * environment: only PATH (the caller's), VIRTUAL_ENV and CI (if set),
#     HOME=/tmp, TMPDIR=/tmp, TERM=dumb, LANG=C.UTF-8, PYTHONDONTWRITEBYTECODE=1,
#     RTCTL_VCAN=1, PYTEST_ADDOPTS (the caller's, else "-p no:cacheprovider"),
#     plus every --env NAME[=VALUE];
#   * stdin /dev/null; stdout+stderr (merged) go to a tty (the VM's 2nd serial
#     port, ttyS1, no CR insertion) that QEMU copies byte for byte to this
#     script's stdout.  Kernel messages go to ttyS0, a log file that is shown
#     with --verbose or, tail only, when the VM fails;
#   * no network at all (QEMU runs with -nic none), no host devices.
#   pytest: the tree is read-only, so pass `-p no:cacheprovider` (it is also the
#   default PYTEST_ADDOPTS inside; without it pytest only warns that it cannot
#   write .pytest_cache).  __pycache__ is not written (PYTHONDONTWRITEBYTECODE=1).
#   Files a test writes under /tmp (tmp_path) are lost; use --share to keep some.
#
# Options:
#   --timeout SECONDS  kill the VM after this long (default 900; 0 = none)
#   --mem MB           guest memory (default 1536)
#   --smp N            guest vCPUs (default 2: multi-threaded TCG, helps when
#                      several processes run at once; a serial test is no faster)
#   --share DIR        also share host DIR READ-WRITE at the same path inside
#                      (repeatable); the way to get result files out
#   --env NAME[=VAL]   pass NAME (with the caller's value, or VAL) to CMD (repeatable)
#   --accel ACCEL      QEMU accelerator (default tcg; kvm hangs at boot here); the CPU model
#                      is "max" (numpy needs x86-64-v2 or later: qemu64 gives SIGILL)
#   --verbose, -v      stream kernel boot messages and the init's steps to stderr
#   --prepare          only install prerequisites and fetch/prepare the kernel
#   -h, --help         this text
#
# Exit status: CMD's exit status.  If the VM never reports one: 124 when the
# timeout fired, 125 for any other failure (VM setup failed, kernel panic,
# QEMU error).  A "vcan_qemu: ..." message on stderr says which.  The last
# stderr line of a completed run is "vcan_qemu: command exited N (VM wall time Ts)".
#
# Prerequisites (Debian packages, installed with apt-get if missing, needs root
# or sudo): qemu-system-x86 busybox-static cpio kmod can-utils.
# The kernel package named by `apt-cache depends linux-image-amd64` is
# downloaded (`apt-get download`, not installed), unpacked with `dpkg -x` into
#   ${RTCTL_VCAN_CACHE:-${XDG_CACHE_HOME:-$HOME/.cache}/rtctl-vcan}/
# (about 400 MB) and reused by later runs; a newer Debian kernel ABI replaces it.
# Offline, the newest cached kernel is used.  Concurrent runs are fine (a lock
# serialises the preparation; each VM has its own vcan0).
#
# Environment knobs: RTCTL_VCAN_CACHE (cache dir), RTCTL_VCAN_EXTRA_MODULES,
# RTCTL_VCAN_9P_CACHE (9p cache mode of the read-only root: loose (default,
# fastest; a host file changed while the VM runs may be seen stale), mmap or
# none), RTCTL_VCAN_QEMU_ARGS (extra QEMU args, word-split).
#
# Protocol: the VM's /init (tools/vcan/init.sh) writes, through the kernel log
# on ttyS0,  RTCTL_VCAN_RC=<n> token=<random per run>  and this script exits
# with <n> only when it finds that line with its own token.

set -euo pipefail

die() { echo "vcan_qemu: $*" >&2; exit 125; }
note() { echo "vcan_qemu: $*" >&2; }

SCRIPT_DIR=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
INIT_TEMPLATE="$SCRIPT_DIR/vcan/init.sh"

TIMEOUT=900
MEM=1536
SMP=2
ACCEL=tcg
VERBOSE=0
PREPARE_ONLY=0
SHARES=()
ENV_ARGS=()

usage() { sed -n '2,/^$/{s/^# \{0,1\}//;p}' "${BASH_SOURCE[0]}"; }

while [ $# -gt 0 ]; do
    case "$1" in
        --timeout) TIMEOUT=${2:?--timeout needs SECONDS}; shift 2 ;;
        --timeout=*) TIMEOUT=${1#*=}; shift ;;
        --mem) MEM=${2:?--mem needs MB}; shift 2 ;;
        --mem=*) MEM=${1#*=}; shift ;;
        --smp) SMP=${2:?--smp needs N}; shift 2 ;;
        --smp=*) SMP=${1#*=}; shift ;;
        --share) SHARES+=("${2:?--share needs DIR}"); shift 2 ;;
        --share=*) SHARES+=("${1#*=}"); shift ;;
        --env) ENV_ARGS+=("${2:?--env needs NAME[=VALUE]}"); shift 2 ;;
        --env=*) ENV_ARGS+=("${1#*=}"); shift ;;
        --accel) ACCEL=${2:?--accel needs a value}; shift 2 ;;
        --accel=*) ACCEL=${1#*=}; shift ;;
        --verbose|-v) VERBOSE=1; shift ;;
        --prepare) PREPARE_ONLY=1; shift ;;
        -h|--help) usage; exit 0 ;;
        --) shift; break ;;
        -*) die "unknown option $1 (use -- before a command that starts with -)" ;;
        *) break ;;
    esac
done

[[ "$TIMEOUT" =~ ^[0-9]+$ ]] || die "--timeout must be whole seconds"
[[ "$MEM" =~ ^[0-9]+$ ]] || die "--mem must be MB"
[[ "$SMP" =~ ^[0-9]+$ ]] || die "--smp must be a number"
if [ "$PREPARE_ONLY" = 0 ] && [ $# -eq 0 ]; then
    usage >&2
    die "no command given"
fi
[ -f "$INIT_TEMPLATE" ] || die "missing $INIT_TEMPLATE"

PROJ=$(pwd -P)
case "$PROJ" in
    /proc|/proc/*|/sys|/sys/*|/dev|/dev/*) die "cannot run from $PROJ" ;;
esac

# ---------------------------------------------------------------------------
# Prerequisites
# ---------------------------------------------------------------------------
export PATH="$PATH:/usr/sbin:/sbin"
SUDO=()
if [ "$(id -u)" != 0 ]; then
    if command -v sudo >/dev/null 2>&1; then SUDO=(sudo -n); fi
fi

apt_updated=0
apt_update() {
    [ "$apt_updated" = 1 ] && return 0
    note "apt-get update"
    "${SUDO[@]}" apt-get update -qq -o DPkg::Lock::Timeout=600 >&2 || note "apt-get update failed"
    apt_updated=1
}

pkg_ok() { dpkg-query -W -f='${Status}' "$1" 2>/dev/null | grep -q 'install ok installed'; }

ensure_packages() {
    local missing=() p
    for p in qemu-system-x86 busybox-static cpio kmod can-utils; do
        pkg_ok "$p" || missing+=("$p")
    done
    [ ${#missing[@]} -eq 0 ] && return 0
    if [ "$(id -u)" != 0 ] && [ ${#SUDO[@]} -eq 0 ]; then
        die "missing Debian packages: ${missing[*]} (run as root or: sudo apt-get install ${missing[*]})"
    fi
    note "installing Debian packages: ${missing[*]}"
    local apt=(env DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends
               -o DPkg::Lock::Timeout=600 "${missing[@]}")
    if ! "${SUDO[@]}" "${apt[@]}" >&2 </dev/null; then
        apt_update
        "${SUDO[@]}" "${apt[@]}" >&2 </dev/null || die "apt-get install ${missing[*]} failed"
    fi
}
CACHE=${RTCTL_VCAN_CACHE:-${XDG_CACHE_HOME:-$HOME/.cache}/rtctl-vcan}
mkdir -p "$CACHE"
exec 9>"$CACHE/.lock"
flock 9   # one preparer at a time (packages, kernel); concurrent runs share the result
ensure_packages

QEMU=$(command -v qemu-system-x86_64) || die "qemu-system-x86_64 not found"
BUSYBOX=/bin/busybox
[ -x "$BUSYBOX" ] || die "$BUSYBOX (busybox-static) not found"
DEPMOD=$(command -v depmod) || die "depmod (kmod) not found"

# ---------------------------------------------------------------------------
# Kernel: download (not install), unpack, depmod -- cached
# ---------------------------------------------------------------------------

kernel_pkg() {
    apt-cache depends linux-image-amd64 2>/dev/null \
        | awk '$1 == "Depends:" && $2 ~ /^linux-image-[0-9]/ { print $2; exit }'
}

KPKG=$(kernel_pkg || true)
if [ -z "$KPKG" ]; then
    apt_update
    KPKG=$(kernel_pkg || true)
fi

if [ -n "$KPKG" ]; then
    KROOT="$CACHE/$KPKG"
    if [ ! -f "$KROOT/.ready" ]; then
        note "preparing kernel $KPKG in $CACHE (one-time)"
        rm -rf "$KROOT" "$KROOT.tmp" "$CACHE/dl"
        mkdir -p "$CACHE/dl" "$KROOT.tmp"
        if ! (cd "$CACHE/dl" && apt-get download -q -o APT::Sandbox::User=root "$KPKG" >&2); then
            apt_update
            (cd "$CACHE/dl" && apt-get download -q -o APT::Sandbox::User=root "$KPKG" >&2) \
                || die "apt-get download $KPKG failed"
        fi
        dpkg -x "$CACHE"/dl/"$KPKG"_*.deb "$KROOT.tmp" || die "dpkg -x failed"
        rm -rf "$CACHE/dl"
        kver_tmp=$(basename "$(ls -d "$KROOT.tmp"/lib/modules/*/ | head -n1)")
        "$DEPMOD" -b "$KROOT.tmp" "$kver_tmp" || die "depmod failed"
        touch "$KROOT.tmp/.ready"
        mv "$KROOT.tmp" "$KROOT"
        # Drop kernels of older Debian ABIs.
        for old in "$CACHE"/linux-image-*; do
            [ "$old" = "$KROOT" ] || rm -rf "$old"
        done
    fi
else
    # Offline / no package lists: newest cached kernel.
    KROOT=$(ls -d "$CACHE"/linux-image-*/.ready 2>/dev/null | sort -V | tail -n1 || true)
    [ -n "$KROOT" ] || die "apt-cache cannot name the kernel (linux-image-amd64) and nothing is cached in $CACHE"
    KROOT=$(dirname "$KROOT")
    note "apt-cache names no kernel; using cached $(basename "$KROOT")"
fi
flock -u 9

KVER=$(basename "$(ls -d "$KROOT"/lib/modules/*/ | head -n1)")
VMLINUZ="$KROOT/boot/vmlinuz-$KVER"
MODDIR="$KROOT/lib/modules/$KVER"
[ -f "$VMLINUZ" ] || die "no $VMLINUZ"
[ -f "$MODDIR/modules.dep" ] || die "no $MODDIR/modules.dep"

if [ "$PREPARE_ONLY" = 1 ]; then
    note "ready: kernel $KVER ($VMLINUZ)"
    exit 0
fi

# Module load order from modules.dep: each wanted module after its deps.
WANT_MODULES="9pnet_virtio 9p virtio_pci can-raw can-bcm vcan ${RTCTL_VCAN_EXTRA_MODULES:-}"
MODULE_ORDER=$(awk -v want="$WANT_MODULES" '
    function norm(s) { sub(/^.*\//, "", s); sub(/\.ko(\.[a-z]+)?$/, "", s); gsub(/-/, "_", s); return s }
    function visit(name,   d, n, i, parts) {
        if (name in done) return
        if (!(name in path)) {
            if (name in builtin) { done[name] = 1; return }
            print "MISSING " name; missing = 1; return
        }
        done[name] = 1
        n = split(deps[name], parts, " ")
        for (i = 1; i <= n; i++) visit(norm(parts[i]))
        print path[name]
    }
    FILENAME ~ /modules\.builtin$/ { builtin[norm($1)] = 1; next }
    {
        f = $1; sub(/:$/, "", f); m = norm(f)
        path[m] = f; d = $0; sub(/^[^:]*:[ ]*/, "", d); deps[m] = d
    }
    END {
        n = split(want, w, " ")
        for (i = 1; i <= n; i++) visit(norm(w[i]))
        exit missing
    }' "$MODDIR/modules.builtin" "$MODDIR/modules.dep") \
    || die "kernel $KVER lacks modules: $(printf '%s\n' "$MODULE_ORDER" | sed -n 's/^MISSING //p' | tr '\n' ' ')"

# ---------------------------------------------------------------------------
# Initramfs
# ---------------------------------------------------------------------------
RUNDIR=$(mktemp -d "${TMPDIR:-/tmp}/rtctl-vcan.XXXXXX")
QEMU_PID=
TAIL_PID=
cleanup() {
    if [ -n "$QEMU_PID" ]; then
        # timeout(1) or QEMU itself, and QEMU through its pidfile
        kill "$QEMU_PID" 2>/dev/null || true
        [ -s "$RUNDIR/qemu.pid" ] && { kill "$(cat "$RUNDIR/qemu.pid" 2>/dev/null)" 2>/dev/null || true; }
        wait "$QEMU_PID" 2>/dev/null || true
    fi
    [ -n "$TAIL_PID" ] && { kill "$TAIL_PID" 2>/dev/null || true; }
    rm -rf "$RUNDIR"
}
trap cleanup EXIT
trap 'exit 130' INT
trap 'exit 143' TERM

# POSIX single-quoting (safe for busybox sh and for /bin/sh in the chroot).
sq() { local s=${1//\'/\'\\\'\'}; printf "'%s'" "$s"; }

IR="$RUNDIR/initramfs"
mkdir -p "$IR/bin" "$IR/lib/modules"
cp "$BUSYBOX" "$IR/bin/busybox"
cp "$INIT_TEMPLATE" "$IR/init"
chmod 755 "$IR/init" "$IR/bin/busybox"
: > "$IR/modules.order"
while read -r rel; do
    [ -n "$rel" ] || continue
    cp "$MODDIR/$rel" "$IR/lib/modules/"
    basename "$rel" >> "$IR/modules.order"
done <<< "$MODULE_ORDER"

TOKEN=$(od -An -N8 -tx1 /dev/urandom | tr -d ' \n')
CACHE_MODE=${RTCTL_VCAN_9P_CACHE:-loose}
case "$CACHE_MODE" in none|loose|mmap|fscache) ;; *) die "RTCTL_VCAN_9P_CACHE: none, loose, mmap or fscache" ;; esac

share_list=
for s in "${SHARES[@]+"${SHARES[@]}"}"; do
    [ -d "$s" ] || die "--share $s: not a directory"
    s=$(cd "$s" && pwd -P)
    case "$s" in *$'\n'*) die "--share: newline in path" ;; esac
    share_list+="$s"$'\n'
done

{
    echo "RTCTL_TOKEN=$(sq "$TOKEN")"
    echo "RTCTL_PROJ=$(sq "$PROJ")"
    echo "RTCTL_SHARES=$(sq "$share_list")"
    echo "RTCTL_VERBOSE=$(sq "$VERBOSE")"
    echo "RTCTL_MSIZE=512000"
    echo "RTCTL_CACHE=$(sq "$CACHE_MODE")"
} > "$IR/rtctl-vcan.conf"

{
    printf '%s ' "$(sq "PATH=$PATH")" "'HOME=/tmp'" "'TMPDIR=/tmp'" "'TERM=dumb'" \
        "'LANG=C.UTF-8'" "'PYTHONDONTWRITEBYTECODE=1'" "'RTCTL_VCAN=1'" "'NUMBA_DISABLE_JIT=1'" \
        "$(sq "PYTEST_ADDOPTS=${PYTEST_ADDOPTS:--p no:cacheprovider}")"
    [ -n "${VIRTUAL_ENV:-}" ] && printf '%s ' "$(sq "VIRTUAL_ENV=$VIRTUAL_ENV")"
    [ -n "${CI:-}" ] && printf '%s ' "$(sq "CI=$CI")"
    for e in "${ENV_ARGS[@]+"${ENV_ARGS[@]}"}"; do
        name=${e%%=*}
        [[ "$name" =~ ^[A-Za-z_][A-Za-z0-9_]*$ ]] || die "--env $e: bad variable name"
        if [[ "$e" == *=* ]]; then
            printf '%s ' "$(sq "$e")"
        elif [ -n "${!name+x}" ]; then
            printf '%s ' "$(sq "$name=${!name}")"
        fi
    done
    echo
} > "$IR/rtctl-vcan.env"

{
    echo "cd $(sq "$PROJ") || { echo 'vcan_qemu: project dir not visible in the VM' >&2; exit 126; }"
    printf 'exec'
    for a in "$@"; do printf ' %s' "$(sq "$a")"; done
    echo
} > "$IR/rtctl-vcan.run"

(cd "$IR" && find . -print0 | LC_ALL=C sort -z | cpio --null -o -H newc --quiet | gzip -1) \
    > "$RUNDIR/initrd.gz" || die "building the initramfs failed"

# ---------------------------------------------------------------------------
# Boot
# ---------------------------------------------------------------------------
if [ "$VERBOSE" = 1 ]; then
    KLOG="loglevel=7"
else
    KLOG="quiet loglevel=3"
fi
APPEND="console=ttyS0 panic=-1 $KLOG printk.devkmsg=on mitigations=off tsc=reliable no_timer_check i8042.noaux i8042.nokbd i8042.nopnp 8250.nr_uarts=2"
LOG="$RUNDIR/console.log"

QEMU_ARGS=(
    -accel "$ACCEL" -cpu max -m "$MEM" -smp "$SMP"
    -nodefaults -no-user-config -display none -no-reboot
    -chardev "file,id=con0,path=$LOG" -serial chardev:con0
    -chardev stdio,id=out0 -serial chardev:out0
    -kernel "$VMLINUZ" -initrd "$RUNDIR/initrd.gz" -append "$APPEND"
    -virtfs "local,path=/,mount_tag=hostroot,security_model=none,readonly=on,multidevs=remap"
    -nic none
)
i=0
while read -r s; do
    [ -n "$s" ] || continue
    QEMU_ARGS+=(-virtfs "local,path=$s,mount_tag=share$i,security_model=none,multidevs=remap")
    i=$((i + 1))
done <<< "$share_list"
# shellcheck disable=SC2206
[ -n "${RTCTL_VCAN_QEMU_ARGS:-}" ] && QEMU_ARGS+=($RTCTL_VCAN_QEMU_ARGS)

[ "$VERBOSE" = 1 ] && note "kernel $KVER, modules: $(tr '\n' ' ' < "$IR/modules.order")"

start=$(date +%s.%N)
# ttyS1 (CMD's output) is QEMU's stdout, i.e. ours; ttyS0 (kernel console,
# init messages, the exit-code marker) goes to $LOG.  stdin is /dev/null so
# QEMU never touches a tty.  QEMU runs in the background so that a signal to
# this script reaches the trap at once (which then kills QEMU).
TIMEOUT_CMD=()
[ "$TIMEOUT" -gt 0 ] && TIMEOUT_CMD=(timeout --foreground --kill-after=10 "$TIMEOUT")
: > "$LOG"
"${TIMEOUT_CMD[@]}" "$QEMU" "${QEMU_ARGS[@]}" -pidfile "$RUNDIR/qemu.pid" \
    </dev/null 2>"$RUNDIR/qemu.err" &
QEMU_PID=$!
if [ "$VERBOSE" = 1 ]; then
    # follows the console until QEMU is gone, then prints what is left and exits
    tail -s 0.2 --pid="$QEMU_PID" -n +1 -f "$LOG" | tr -d '\r' >&2 &
    TAIL_PID=$!
fi
qrc=0
wait "$QEMU_PID" || qrc=$?
QEMU_PID=
if [ -n "$TAIL_PID" ]; then
    wait "$TAIL_PID" || true
    TAIL_PID=
fi
end=$(date +%s.%N)
elapsed=$(awk -v a="$start" -v b="$end" 'BEGIN { printf "%.1f", b - a }')

if [ -s "$RUNDIR/qemu.err" ]; then
    sed 's/^/vcan_qemu: qemu: /' "$RUNDIR/qemu.err" >&2
fi

show_console_tail() {
    [ "$VERBOSE" = 1 ] && return 0
    [ -s "$LOG" ] || return 0
    echo "vcan_qemu: ---- last lines of the VM console ----" >&2
    tr -d '\r' < "$LOG" | tail -n 40 >&2
    echo "vcan_qemu: ----" >&2
}

marker=$(tr -d '\r' < "$LOG" | grep -a -o -E "RTCTL_VCAN_(RC=[0-9]+|SETUP_FAILED) token=$TOKEN.*" | tail -n1 || true)
case "$marker" in
    RTCTL_VCAN_RC=*)
        rc=${marker#RTCTL_VCAN_RC=}
        rc=${rc%% *}
        note "command exited $rc (VM wall time ${elapsed}s)"
        exit "$rc"
        ;;
    RTCTL_VCAN_SETUP_FAILED*)
        show_console_tail
        die "VM setup failed: ${marker#*: } (rerun with --verbose)"
        ;;
esac
if [ "$qrc" = 124 ] || [ "$qrc" = 137 ]; then
    show_console_tail
    note "TIMEOUT: the VM was killed after ${TIMEOUT}s without reporting an exit code"
    exit 124
fi
show_console_tail
die "the VM ended (qemu exit $qrc, ${elapsed}s) without reporting the command's exit code (crash? kernel panic? rerun with --verbose)"
