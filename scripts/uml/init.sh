#!/bin/bash
# init.sh - PID 1 inside the user-mode Linux guest started by scripts/uml-run.
#
# The root filesystem is the host's own "/" (hostfs), so every host path and
# binary is visible here.  scripts/uml-run copies this file into a private run
# directory on the host (under /tmp, which the guest shares) and passes that
# directory on the kernel command line as UML_RUN_DIR=...; the kernel hands
# unknown NAME=value parameters to init as environment variables.
#
# Files in $UML_RUN_DIR (written by uml-run unless noted):
#   env.sh        exports of the caller's environment
#   cmd.sh        "cd DIR && exec COMMAND ARGS..." (quoted by the harness)
#   config        VCAN_COUNT, VCAN_MTU, MODULE_DIR, MERGE_STDERR
#   stdout/stderr the command's output (appended here, streamed by the host)
#   setup.log     (written here) output of the guest setup steps
#   ready         (written here) uptime when setup finished, for boot timing
#   status        (written here) exit status of the command
#   init_error    (written here) why setup failed; no status is written then
#
# It never runs the command if any required setup step fails, and it always
# ends with a forced power-off so the host process exits.

export PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin
D=${UML_RUN_DIR:-}

finish() {
    sync
    # -f: no init system to ask; the kernel halts and linux.uml exits.
    poweroff -f
    # Should not be reached; make sure PID 1 never exits (would panic).
    while :; do sleep 3600; done
}

fail() {
    echo "uml-init: ERROR: $*" >&2
    if [ -n "$D" ] && [ -d "$D" ]; then
        echo "$*" >> "$D/init_error"
        [ -f "$D/setup.log" ] && { echo "--- setup.log ---"; cat "$D/setup.log"; } >> "$D/init_error"
    fi
    finish
}

[ -n "$D" ] || { echo "uml-init: ERROR: UML_RUN_DIR not set on the kernel command line" >&2; finish; }

# Kernel messages already go to the console log; log setup steps to a file.
exec 3>>"$D/setup.log" || fail "cannot write $D/setup.log (is hostfs mounted rw?)"
log() { echo "uml-init: $*" >&3; }
run() { log "+ $*"; "$@" >&3 2>&1; }

# shellcheck source=/dev/null
. "$D/config" || fail "cannot read $D/config"

# --- pseudo filesystems (mounted inside the guest only; the host is untouched)
mountpoint -q /proc || run mount -t proc proc /proc || fail "mount /proc failed"
mountpoint -q /sys  || run mount -t sysfs sysfs /sys || fail "mount /sys failed"
# /dev: a devtmpfs of the guest's own devices instead of the host's /dev.
mountpoint -q /dev  || run mount -t devtmpfs devtmpfs /dev || fail "mount /dev failed"
[ -d /dev/pts ] || mkdir -p /dev/pts
mountpoint -q /dev/pts || run mount -t devpts -o gid=5,mode=620,ptmxmode=666 devpts /dev/pts || fail "mount /dev/pts failed"
[ -e /dev/ptmx ] || ln -s pts/ptmx /dev/ptmx
[ -d /dev/shm ] || mkdir -p /dev/shm
# POSIX shared memory / semaphores (python multiprocessing needs these).
mountpoint -q /dev/shm || run mount -t tmpfs -o mode=1777 shm /dev/shm || fail "mount /dev/shm failed"
[ -e /dev/fd ] || ln -s /proc/self/fd /dev/fd
[ -e /dev/stdin ] || ln -s /proc/self/fd/0 /dev/stdin
[ -e /dev/stdout ] || ln -s /proc/self/fd/1 /dev/stdout
[ -e /dev/stderr ] || ln -s /proc/self/fd/2 /dev/stderr
# /run: private, so two guests (or guest and host) never share pid/lock files.
mountpoint -q /run || run mount -t tmpfs -o mode=755 run /run || fail "mount /run failed"
# /tmp is deliberately NOT mounted over: it is the host's /tmp (via hostfs),
# which is how the run directory and any files the caller passes get here.

hostname uml-vcan 2>/dev/null || true
run ip link set lo up || fail "ip link set lo up failed"

# --- CAN modules (order: dependencies first)
[ -n "${MODULE_DIR:-}" ] || MODULE_DIR=/usr/lib/uml/modules/$(uname -r)
[ -d "$MODULE_DIR" ] || fail "module directory $MODULE_DIR not found (kernel $(uname -r))"
REQUIRED="net/can/can.ko drivers/net/can/dev/can-dev.ko net/can/can-raw.ko net/can/can-bcm.ko drivers/net/can/vcan.ko"
OPTIONAL="net/can/can-gw.ko net/can/j1939/can-j1939.ko drivers/net/can/vxcan.ko"
for m in $REQUIRED; do
    run insmod "$MODULE_DIR/kernel/$m" || fail "insmod $m failed (see setup.log)"
done
for m in $OPTIONAL; do
    [ -f "$MODULE_DIR/kernel/$m" ] && { run insmod "$MODULE_DIR/kernel/$m" || log "optional module $m not loaded"; }
done

# --- virtual CAN interfaces vcan0 .. vcan(N-1)
i=0
while [ "$i" -lt "${VCAN_COUNT:-1}" ]; do
    run ip link add dev "vcan$i" type vcan || fail "ip link add vcan$i failed"
    if [ -n "${VCAN_MTU:-}" ]; then
        run ip link set dev "vcan$i" mtu "$VCAN_MTU" || fail "setting mtu $VCAN_MTU on vcan$i failed"
    fi
    run ip link set dev "vcan$i" up || fail "ip link set vcan$i up failed"
    i=$((i + 1))
done
run ip -details link show type vcan

read -r up _ < /proc/uptime
echo "$up" > "$D/ready"
log "setup done after ${up}s of guest uptime"

# --- the command
errfile=$D/stderr
[ "${MERGE_STDERR:-0}" = 1 ] && errfile=$D/stdout
(
    # shellcheck source=/dev/null
    . "$D/env.sh"
    exec /bin/bash "$D/cmd.sh"
) < /dev/null >> "$D/stdout" 2>> "$errfile"
rc=$?
echo "$rc" > "$D/status.tmp" && mv "$D/status.tmp" "$D/status"
log "command exited with status $rc"
exec 3>&-
finish
