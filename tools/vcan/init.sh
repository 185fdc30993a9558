#!/bin/busybox sh
# /init of the initramfs that tools/vcan_qemu.sh builds (PID 1 inside the VM).
#
# Runs with only the static busybox of the initramfs.  The host script puts
# next to it:
#   /rtctl-vcan.conf   shell variables (single-quoted): RTCTL_TOKEN, RTCTL_PROJ,
#                      RTCTL_SHARES (newline separated host paths), RTCTL_VERBOSE,
#                      RTCTL_MSIZE, RTCTL_CACHE
#   /rtctl-vcan.env    NAME=VALUE lines (single-quoted values) for `env -i`
#   /rtctl-vcan.run    the POSIX sh script that cd's to the project and runs CMD
#   /modules.order     the .ko files under /lib/modules, in load order
#
# Two serial ports:
#   ttyS0  kernel console + this init's messages -> a log file on the host
#   ttyS1  CMD's stdout and stderr                -> the host script's stdout
# Protocol with the host, through the kernel log (/dev/kmsg, printed on ttyS0
# synchronously, so it cannot be lost in a tty buffer at power-off):
#   RTCTL_VCAN_RC=<exit code of CMD> token=<RTCTL_TOKEN>
# or, when the VM setup fails before CMD runs,
#   RTCTL_VCAN_SETUP_FAILED token=<RTCTL_TOKEN>: <reason>
# The host script only believes a line carrying its own random token.

/bin/busybox mkdir -p /bin /sbin /usr/bin /usr/sbin /proc /sys /dev /host /keep
/bin/busybox --install -s
export PATH=/bin:/sbin:/usr/bin:/usr/sbin

mount -t proc proc /proc
mount -t sysfs sysfs /sys
mount -t devtmpfs devtmpfs /dev

. /rtctl-vcan.conf

say() { [ "$RTCTL_VERBOSE" = 1 ] && echo "rtctl-vcan init: $*"; return 0; }
kmsg() { echo "<2>$*" > /dev/kmsg; }

halt() {
    sync
    poweroff -f
    # poweroff -f should not return; if it does, panic=-1 + -no-reboot ends QEMU.
    exit 1
}

fail() {
    kmsg "RTCTL_VCAN_SETUP_FAILED token=$RTCTL_TOKEN: $*"
    halt
}

# --- kernel modules ---------------------------------------------------------
while read -r ko; do
    [ -n "$ko" ] || continue
    say "insmod $ko"
    insmod "/lib/modules/$ko" || fail "insmod $ko failed"
done < /modules.order

# --- the host's root filesystem, read-only, at /host --------------------------
mount -t 9p -o "trans=virtio,version=9p2000.L,ro,msize=$RTCTL_MSIZE,cache=$RTCTL_CACHE" \
    hostroot /host || fail "mounting the host root over 9p failed"

mount --bind /proc /host/proc || fail "bind /proc"
mount --bind /sys /host/sys || fail "bind /sys"
mkdir -p /dev/pts /dev/shm
mount -t devpts -o gid=5,mode=620,ptmxmode=666 devpts /dev/pts
mount -t tmpfs -o mode=1777 tmpfs /dev/shm
mount --rbind /dev /host/dev || fail "bind /dev"

# Writable scratch space.  Paths under these that must stay visible (the
# project directory, the read-write shares) are kept with bind mounts made
# before the tmpfs hides them.
TMPFS_PATHS="/tmp /var/tmp"

under_tmpfs() {
    for t in $TMPFS_PATHS; do
        case "$1/" in "$t"/*) return 0 ;; esac
    done
    return 1
}

if under_tmpfs "$RTCTL_PROJ"; then
    mkdir -p /keep/proj
    mount --bind "/host$RTCTL_PROJ" /keep/proj || fail "cannot keep project dir $RTCTL_PROJ"
fi

for t in $TMPFS_PATHS; do
    if [ -d "/host$t" ]; then
        mount -t tmpfs -o mode=1777,size=50% tmpfs "/host$t" || fail "tmpfs on $t"
    fi
done

if [ -d /keep/proj ]; then
    mkdir -p "/host$RTCTL_PROJ"
    mount --move /keep/proj "/host$RTCTL_PROJ" || fail "cannot restore project dir $RTCTL_PROJ"
fi

# Read-write 9p shares (tags share0, share1, ...) at their host paths.
i=0
printf '%s\n' "$RTCTL_SHARES" | while read -r dir; do
    [ -n "$dir" ] || continue
    mkdir -p "/host$dir" 2>/dev/null
    mount -t 9p -o "trans=virtio,version=9p2000.L,rw,msize=$RTCTL_MSIZE,cache=none" \
        "share$i" "/host$dir" || { echo "cannot mount share $dir"; exit 1; }
    say "share$i -> $dir (rw)"
    i=$((i + 1))
done || fail "mounting a read-write share failed"

# --- networking: loopback and vcan0 --------------------------------------------
ip link set lo up
# interface-local IPv6 multicast on lo, so that python-can's udp_multicast works in the VM too
# (tools/bench_transport.py compares it with socketcan in one run); the VM has no other NIC
ip -6 route add multicast ff11::/16 dev lo table local 2>/dev/null
ip link add dev vcan0 type vcan || fail "ip link add vcan0 type vcan failed"
ip link set vcan0 up || fail "ip link set vcan0 up failed"
# 1000-frame transmit queue: a burst from a test must not hit ENOBUFS as early
# as with the default of 10 (the robot's can0 uses txqueuelen 1000 too).
ip link set vcan0 txqueuelen 1000 2>/dev/null

# --- the command ---------------------------------------------------------------
mkdir -p /host/tmp/.rtctl-vcan
cp /rtctl-vcan.run /host/tmp/.rtctl-vcan/run.sh
say "running in $RTCTL_PROJ"

# `env -i` with the prepared variables; CMD gets no stdin; its output goes to
# ttyS1 with no CR insertion ('\n' stays '\n').  The redirection is closed
# when CMD is done: that last close of ttyS1 waits until the UART has sent
# everything (unless CMD left a background process holding ttyS1 open).
eval "set -- $(cat /rtctl-vcan.env)"
{
    stty -F /dev/ttyS1 -onlcr 2>/dev/null
    env -i "$@" chroot /host /bin/sh /tmp/.rtctl-vcan/run.sh
} </dev/null >/dev/ttyS1 2>&1
rc=$?

kmsg "RTCTL_VCAN_RC=$rc token=$RTCTL_TOKEN"
halt
