#!/bin/busybox sh
# shellcheck shell=sh
# /init of the vcan-vm initramfs (built by tools/vcan-vm).
#
# Loads the modules listed in /modules.list, mounts the host's root over 9p at
# /host, creates vcan0 (CAN FD, MTU 72), then runs /host$RUN/cmd.sh chrooted into
# the host's root with stdout on ttyS1 and stderr on ttyS2. The exit status goes
# to $RUN/rc on the share. Kernel messages and this script's own diagnostics go to
# ttyS0. Parameters come on the kernel command line: vcanvm_run=DIR (the run
# directory the host created), vcanvm_timeout=S (a guest-side limit, a second
# guard behind the host's, so that a VM never outlives its run), vcanvm_9p_cache=
# MODE (the share's 9p cache mode; "sync" before power-off flushes what the
# command wrote).

/bin/busybox mkdir -p /proc /sys /dev /sbin /usr/bin /usr/sbin /host /run
/bin/busybox --install -s
export PATH=/sbin:/bin:/usr/sbin:/usr/bin

mount -t proc proc /proc
mount -t sysfs sysfs /sys
mount -t devtmpfs devtmpfs /dev

RUN=
TIMEOUT=600
CACHE=loose
read -r cmdline </proc/cmdline
for word in $cmdline; do
    case "$word" in
        vcanvm_run=*) RUN=${word#vcanvm_run=} ;;
        vcanvm_timeout=*) TIMEOUT=${word#vcanvm_timeout=} ;;
        vcanvm_9p_cache=*) CACHE=${word#vcanvm_9p_cache=} ;;
    esac
done

say() { echo "vcan-vm-init: $*" >/dev/console; }

# Record why setup failed (on the share when it is mounted) and stop the VM.
fail() {
    say "error: $*"
    if [ -n "$RUN" ] && [ -d "/host$RUN" ]; then
        echo "$*" >"/host$RUN/setup-error"
    fi
    poweroff -f
}

[ -n "$RUN" ] || fail "no vcanvm_run= on the kernel command line"

# Second guard: the host kills qemu at its own limit; this stops a guest whose
# host side died without cleaning up.
(sleep "$((TIMEOUT + 30))" && say "guest-side time limit reached" && poweroff -f) &

while read -r ko; do
    [ -n "$ko" ] || continue
    insmod "/lib/modules/$ko" || fail "insmod $ko failed"
done </modules.list

mount -t 9p -o "trans=virtio,version=9p2000.L,msize=262144,cache=$CACHE" host /host \
    || fail "cannot mount the host's root over 9p (mount_tag host, cache=$CACHE)"
[ -f "/host$RUN/cmd.sh" ] || fail "/host$RUN/cmd.sh not found on the share"

ip link set lo up
ip link add dev vcan0 type vcan || fail "ip link add dev vcan0 type vcan failed"
ip link set vcan0 mtu 72 || fail "ip link set vcan0 mtu 72 (CAN FD) failed"
ip link set up vcan0 || fail "ip link set up vcan0 failed"

# The guest's own kernel filesystems over the host's, so that the chrooted
# command sees this kernel (and vcan0), not the host's.
mount -t proc proc /host/proc || fail "cannot mount /proc in the chroot"
mount -t sysfs sysfs /host/sys || fail "cannot mount /sys in the chroot"
mount -t devtmpfs devtmpfs /host/dev || fail "cannot mount /dev in the chroot"
mkdir -p /host/dev/shm /host/dev/pts
mount -t tmpfs -o mode=1777 tmpfs /host/dev/shm
mount -t devpts devpts /host/dev/pts
# TMPDIR of the command: guest memory, not the share (Unix sockets work there).
mount -t tmpfs -o mode=1777 tmpfs "/host$RUN/tmp" || fail "cannot mount tmpfs on $RUN/tmp"

for tty in /dev/ttyS1 /dev/ttyS2; do
    stty -F "$tty" raw -echo 115200 || fail "stty $tty failed"
done
# Pipes, not the serial ttys: the command's output is then not a terminal,
# exactly as in CI.
mkfifo /run/stdout /run/stderr
cat /run/stdout >/dev/ttyS1 &
out_pid=$!
cat /run/stderr >/dev/ttyS2 &
err_pid=$!

: >"/host$RUN/started"
chroot /host /bin/bash "$RUN/cmd.sh" </dev/null >/run/stdout 2>/run/stderr
rc=$?
# A leftover background process of the command may hold the pipes open: wait
# for the readers at most 5 s, then drain the serial ports (stty sets the line
# with TCSADRAIN) so that no output is lost at power-off.
i=0
while [ "$i" -lt 50 ] && { kill -0 "$out_pid" || kill -0 "$err_pid"; } 2>/dev/null; do
    sleep 0.1
    i=$((i + 1))
done
stty -F /dev/ttyS1 raw
stty -F /dev/ttyS2 raw
echo "$rc" >"/host$RUN/rc"
sync
poweroff -f
