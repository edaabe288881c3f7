#!/bin/bash
# selftest.sh - in-guest part of `scripts/uml-run --self-test`.
# Usage: selftest.sh DIR   (DIR holds simdregs, fpref.json made on the host)
# Prints PASS/FAIL/INFO/SKIP lines; exit status 1 if anything failed.
set -u
D=${1:?usage: selftest.sh DIR}
HERE=$(cd -- "$(dirname -- "${BASH_SOURCE[0]}")" && pwd -P)
fails=0
pass() { echo "PASS $*"; }
fail() { echo "FAIL $*"; fails=$((fails + 1)); }

echo "INFO guest kernel $(uname -r), $(nproc) CPU, $(awk '/MemTotal/ {printf "%d MiB", $2/1024}' /proc/meminfo), python $(python3 -c 'import sys; print(sys.version.split()[0])' 2>&1)"

[ "${UML_GUEST:-}" = 1 ] && pass "running inside the UML guest" || fail "UML_GUEST not set: not in the guest?"

mods=$(awk '{print $1}' /proc/modules | sort | tr '\n' ' ')
miss=
for m in can can_raw can_bcm can_dev vcan; do
    case " $mods " in *" $m "*) ;; *) miss="$miss $m" ;; esac
done
[ -z "$miss" ] && pass "CAN modules loaded ($mods)" || fail "modules missing:$miss"

for i in vcan0 vcan1; do
    if ip link show dev "$i" 2>/dev/null | grep -q '<.*UP.*>'; then pass "$i exists and is up"; else fail "$i not up"; fi
done
ip link show dev lo | grep -q '<.*UP.*>' && pass "loopback up" || fail "loopback not up"

# python-can and raw sockets
python3 "$HERE/selftest_can.py" || fails=$((fails + 1))

# can-utils: candump -L records frames sent by cansend; canplayer replays them
if command -v candump >/dev/null && command -v cansend >/dev/null; then
    log=$D/candump.log
    candump -L vcan0 > "$log" 2>&1 &
    cd_pid=$!
    sleep 0.5
    cansend vcan0 18F00400#0102030405060708
    cansend vcan0 123#DEADBEEF
    cansend vcan0 18FEF100#FF
    sleep 0.5
    kill "$cd_pid"; wait "$cd_pid" 2>/dev/null
    if grep -q ' vcan0 18F00400#0102030405060708$' "$log" && grep -q ' vcan0 123#DEADBEEF$' "$log" \
        && grep -q ' vcan0 18FEF100#FF$' "$log"; then
        pass "candump -L vcan0 recorded 3 frames sent by cansend: $(head -1 "$log")"
    else
        fail "candump -L did not record the cansend frames:"; cat "$log"
    fi
    if command -v canplayer >/dev/null; then
        candump -L vcan1 > "$D/replay.log" 2>&1 &
        cd_pid=$!
        sleep 0.5
        canplayer -I "$log" vcan1=vcan0
        sleep 0.5
        kill "$cd_pid"; wait "$cd_pid" 2>/dev/null
        n=$(grep -c ' vcan1 ' "$D/replay.log")
        [ "$n" -eq 3 ] && pass "canplayer replayed the log onto vcan1 ($n frames)" \
            || { fail "canplayer replay: $n frames on vcan1, expected 3"; cat "$D/replay.log"; }
    fi
else
    fail "can-utils (candump/cansend) not found in PATH=$PATH"
fi

# SIMD register state per thread, and numpy results vs. the host
if [ -x "$D/simdregs" ]; then
    out=$("$D/simdregs" 4 1.5 2>&1); rc=$?
    [ "$rc" -eq 0 ] && pass "SIMD registers preserved across context switches: $out" \
        || fail "SIMD register state corrupted (rc=$rc): $out"
    # two processes at once, each with threads
    "$D/simdregs" 3 1 > "$D/simd.a" 2>&1 & a=$!
    "$D/simdregs" 3 1 > "$D/simd.b" 2>&1 & b=$!
    wait "$a"; ra=$?; wait "$b"; rb=$?
    [ "$ra" -eq 0 ] && [ "$rb" -eq 0 ] && pass "SIMD registers preserved, 2 processes x 3 threads" \
        || fail "SIMD registers corrupted with 2 processes: $(cat "$D/simd.a" "$D/simd.b")"
else
    echo "SKIP SIMD register probe (not built on host)"
fi
if [ -f "$D/fpref.json" ]; then
    python3 "$HERE/fpcheck.py" check "$D/fpref.json" || fails=$((fails + 1))
else
    echo "SKIP numpy bit-identity check (no host reference)"
fi

# /dev/shm and /tmp sharing
python3 -c 'import multiprocessing as m; l = m.Lock(); l.acquire(); l.release()' 2>&1 \
    && pass "POSIX semaphores (/dev/shm) usable" || fail "multiprocessing.Lock failed"
echo guest-wrote-this > "$D/from-guest.txt" && pass "host /tmp shared with the guest (wrote $D/from-guest.txt)" \
    || fail "cannot write to host /tmp"

if [ "$fails" -eq 0 ]; then echo "IN-GUEST CHECKS PASSED"; exit 0; fi
echo "IN-GUEST CHECKS FAILED: $fails"
exit 1
