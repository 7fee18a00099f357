#!/bin/busybox sh
# /init of the vcan stage's initramfs (built by run-in-qemu.sh): busybox + 15 kernel modules.
# Mounts the host's root (9p, read-only), lays the repo's byte-code over the repo (overlayfs),
# mounts the results share, makes vcan0 with the host's iproute2, runs tests/vcan with the
# host's venv Python in a chroot, writes pytest's exit code to the results share and powers
# off. qemu exits 0 whatever happens here: the host judges results/rc and results/junit.xml.
# The run folder (on the host, visible through the 9p root) comes as hil_vcan_run=DIR on the
# kernel command line; DIR/guest.env names PYTHON, REPO and PYTEST_TIMEOUT.

/bin/busybox --install -s /bin
export PATH=/bin
mount -t proc proc /proc
mount -t sysfs sysfs /sys
mount -t devtmpfs devtmpfs /dev

say() { echo "vcan guest [$(cut -d' ' -f1 /proc/uptime) s]: $*"; }
results=""
finish() {  # $1: the exit code to record
    if [ -n "$results" ]; then
        echo "$1" > "$results/rc"
        sync
        umount "$results" 2>/dev/null
    fi
    say "powering off (rc $1)"
    poweroff -f
    sleep 60
}
fail() { say "FAIL: $*"; [ -n "$results" ] && echo "$*" > "$results/guest-error"; finish 99; }

say "kernel $(uname -r) up"
for m in virtio_ring virtio virtio_pci_modern_dev virtio_pci_legacy_dev virtio_pci netfs fscache \
         9pnet 9pnet_virtio 9p overlay can can-raw can-dev vcan; do
    if [ -f "/lib/modules/$m.ko" ]; then
        insmod "/lib/modules/$m.ko" || fail "insmod $m"
    fi  # absent: built into this kernel (run-in-qemu.sh checked modules.builtin)
done

run=""
for word in $(cat /proc/cmdline); do
    case "$word" in hil_vcan_run=*) run="${word#hil_vcan_run=}" ;; esac
done
[ -n "$run" ] || fail "no hil_vcan_run=DIR on the kernel command line"

mkdir -p /host
mount -t 9p -o trans=virtio,version=9p2000.L,msize=512000,ro,cache=loose hostroot /host || fail "mount the host root (9p)"
[ -f "/host$run/guest.env" ] || fail "no $run/guest.env in the host root"
# shellcheck disable=SC1090
. "/host$run/guest.env"
# the repo's byte-code, compiled on the host, laid over the repo (read-only overlay, no upper dir)
mount -t overlay repo-pyc -o "ro,lowerdir=/host$run/pyc:/host$REPO" "/host$REPO" || fail "mount the byte-code overlay"
mount -t 9p -o trans=virtio,version=9p2000.L,msize=512000 results "/host$run/results" \
    || fail "mount the results share (9p)"
results="/host$run/results"
# chroot's own /proc, /sys, /dev; scratch space on tmpfs (the host root is read-only)
mount -t proc proc /host/proc
mount -t sysfs sysfs /host/sys
mount -t devtmpfs devtmpfs /host/dev
mkdir -p /host/dev/shm && mount -t tmpfs shm /host/dev/shm
mount -t tmpfs -o size=768m scratch "/host$run/scratch" || fail "mount the scratch tmpfs"
# CAN sockets queue skbs against SO_RCVBUF: under TCG a slow reader (can.logger) would
# overflow the default 208 KiB during a replay of thousands of frames; 8 MiB does not.
echo 8388608 > /proc/sys/net/core/rmem_default
echo 8388608 > /proc/sys/net/core/rmem_max

ip=/usr/sbin/ip
chroot /host $ip link set lo up || fail "ip link set lo up"
chroot /host $ip link add dev vcan0 type vcan || fail "ip link add dev vcan0 type vcan"
chroot /host $ip link set up vcan0 || fail "ip link set up vcan0"
say "vcan0 up; running tests/vcan with $PYTHON"

venv_bin="${PYTHON%/*}"
chroot /host /usr/bin/env -i \
    PATH="$venv_bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin" \
    HOME="$run/scratch" TMPDIR="$run/scratch" LANG=C.UTF-8 TERM=dumb COLUMNS=110 \
    PYTHONDONTWRITEBYTECODE=1 HIL_VCAN_GUEST=1 HIL_VCAN_RESULTS="$run/results" \
    /usr/bin/timeout -k 5 "$PYTEST_TIMEOUT" /bin/sh -c 'cd "$1" && exec "$2" -m pytest -p no:cacheprovider -p no:hypothesispytest \
        --basetemp="$3/pytest" --junitxml="$4/junit.xml" -o junit_family=xunit1 tests/vcan' \
    sh "$REPO" "$PYTHON" "$run/scratch" "$run/results"
rc=$?
say "pytest exit code $rc"
finish "$rc"
