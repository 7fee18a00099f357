#!/usr/bin/env bash
# The vcan stage (issue 5, item 5): boot a Debian Linux kernel with vcan under qemu (TCG) and
# run tests/vcan/ inside it, on a real SocketCAN vcan0, with this machine's Python venv.
#
#   tests/vcan/run-in-qemu.sh            # the python on PATH (or $PYTHON) runs the tests
#
# First run: installs qemu-system-x86 and busybox-static (apt-get), fetches the kernel package
# linux-image-6.1.0-*-amd64 (apt-get download, dpkg -x) into
# ${XDG_CACHE_HOME:-$HOME/.cache}/brake-hil-vcan/ (the host's /boot is not touched). Then, every
# run, in a temp folder: the repo's byte-code, an initramfs (busybox + 15 modules +
# guest-init.sh), qemu with the host's / shared read-only over 9p and a writable results share,
# under a hard timeout ($HIL_VCAN_TIMEOUT s, default 300). Exit 0 only if the tests inside
# passed (qemu exits 0 whatever the guest did: the results share is judged). Ends with a
# summary of what it measured. What was shown to work, and the pitfalls:
# /work/shared/notes/qemu-vcan.md and tests/vcan/README.md.
set -euo pipefail

here="$(cd "$(dirname "$0")" && pwd)"
repo="$(cd "$here/../.." && pwd)"
cache="${XDG_CACHE_HOME:-$HOME/.cache}/brake-hil-vcan"
qemu_timeout="${HIL_VCAN_TIMEOUT:-300}"
# insmod order (no modules.dep and no kmod in the guest)
modules=(virtio_ring virtio virtio_pci_modern_dev virtio_pci_legacy_dev virtio_pci netfs fscache
         9pnet 9pnet_virtio 9p overlay can can-raw can-dev vcan)

say() { echo "vcan stage: $*"; }
die() { echo "vcan stage: FAILED: $*" >&2; exit 1; }
now() { date +%s.%N; }
since() { awk -v a="$1" -v b="$(now)" 'BEGIN { printf "%.1f", b - a }'; }
as_root() {
  if [ "$(id -u)" -eq 0 ]; then
    "$@"
  elif command -v sudo >/dev/null 2>&1 && sudo -n true 2>/dev/null; then
    sudo "$@"
  else
    die "needs root (or password-less sudo) for: $*"
  fi
}

trap 'echo "vcan stage: FAILED at line $LINENO: $BASH_COMMAND" >&2' ERR
t_stage="$(now)"
case "$qemu_timeout" in '' | *[!0-9]*) die "HIL_VCAN_TIMEOUT=$qemu_timeout is not a whole number of seconds" ;; esac
[ "$qemu_timeout" -ge 60 ] || die "HIL_VCAN_TIMEOUT=$qemu_timeout: give the guest at least 60 s"
[ "$(uname -m)" = x86_64 ] || die "this stage boots an amd64 kernel; this machine is $(uname -m)"

# ---------------------------------------------------------------- the Python that runs the tests
py="${PYTHON:-$(command -v python || true)}"
[ -n "$py" ] || die "no python on PATH and no \$PYTHON: activate the project's venv first"
case "$py" in
  */*) ;;
  *) py="$(command -v "$py" || true)"; [ -n "$py" ] || die "\$PYTHON=${PYTHON:-} is not on PATH" ;;
esac
py="$(cd "$(dirname "$py")" && pwd)/$(basename "$py")"  # absolute, symlinks kept (the venv's bin/python)
"$py" -c 'import can, hil, pytest' 2>/dev/null \
  || die "$py cannot import can, hil and pytest: use the venv the project is installed in (pip install -e '.[test]')"

tmp="$(mktemp -d "${TMPDIR:-/tmp}/brake-hil-vcan.XXXXXX")"
qpid=""
streampid=""
cleanup() {
  if [ -n "$qpid" ]; then kill -TERM "$qpid" 2>/dev/null || true; wait "$qpid" 2>/dev/null || true; fi
  if [ -n "$streampid" ]; then wait "$streampid" 2>/dev/null || true; fi
  rm -rf "$tmp"
}
trap cleanup EXIT
trap 'echo "vcan stage: interrupted" >&2; exit 130' INT TERM
case "$tmp$py$repo" in *[[:space:]\'\"]*) die "paths with spaces or quotes are not supported: $tmp $py $repo" ;; esac

# ---------------------------------------------------------------- packages (first run)
t0="$(now)"
need=()
command -v qemu-system-x86_64 >/dev/null 2>&1 || need+=(qemu-system-x86)
if ! dpkg-query -W -f='${Status}' busybox-static 2>/dev/null | grep -q 'install ok installed'; then
  need+=(busybox-static)
fi
if [ "${#need[@]}" -gt 0 ]; then
  command -v apt-get >/dev/null 2>&1 || die "needs the Debian packages ${need[*]} and there is no apt-get here"
  say "installing ${need[*]} with apt-get (first run only)"
  apt_install() { as_root env DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends "${need[@]}"; }
  if ! apt_install >"$tmp/apt.log" 2>&1; then
    say "apt-get install failed; apt-get update and once more"
    as_root apt-get update -q >>"$tmp/apt.log" 2>&1 || { tail -n 20 "$tmp/apt.log" >&2; die "apt-get update failed (no network or no apt sources?)"; }
    apt_install >>"$tmp/apt.log" 2>&1 || { tail -n 20 "$tmp/apt.log" >&2; die "apt-get install ${need[*]} failed"; }
  fi
fi
command -v qemu-system-x86_64 >/dev/null 2>&1 || die "qemu-system-x86_64 not found after installing qemu-system-x86"
busybox="$(dpkg -L busybox-static 2>/dev/null | grep -m1 '/busybox$' || true)"
[ -n "$busybox" ] && [ -x "$busybox" ] || die "busybox-static is installed but its busybox binary was not found"
t_install="$(since "$t0")"

# ---------------------------------------------------------------- the kernel (first run: fetched into the cache)
t0="$(now)"
kernel_note="cached"
# the newest complete one in the cache (delete the cache folder to fetch the current one);
# complete: every module of the list is there or built in
has_modules() {
  local m
  for m in "${modules[@]}"; do
    [ -f "$1/modules/$m.ko" ] || grep -q "/$m\.ko$" "$1/modules.builtin" 2>/dev/null || return 1
  done
}
kdir="$(for d in "$cache"/6.1.0-*-amd64; do if [ -f "$d/.complete" ]; then echo "$d"; fi; done | sort -V | tail -n1)"
if [ -n "$kdir" ] && ! has_modules "$kdir"; then
  say "the cached kernel $(basename "$kdir") lacks a module of this stage's list; fetching it again"
  kdir=""
fi
if [ -z "$kdir" ]; then
  command -v apt-get >/dev/null 2>&1 || die "needs the Debian kernel package linux-image-6.1.0-*-amd64 and there is no apt-get here"
  find_kernel() { apt-cache search --names-only '^linux-image-6\.1\.0-[0-9]+-amd64$' | awk '{print $1}' | sort -V | tail -n1; }
  pkg="$(find_kernel)"
  if [ -z "$pkg" ]; then
    say "no linux-image-6.1.0-*-amd64 in the apt lists; apt-get update"
    as_root apt-get update -q >"$tmp/apt-update.log" 2>&1 || { tail -n 20 "$tmp/apt-update.log" >&2; die "apt-get update failed (no network?)"; }
    pkg="$(find_kernel)"
    [ -n "$pkg" ] || die "no Debian package linux-image-6.1.0-*-amd64 in the apt sources (a Debian 12 bookworm source is needed)"
  fi
  abi="${pkg#linux-image-}"
  say "fetching the kernel package $pkg (apt-get download, first run only) into $cache/$abi"
  mkdir -p "$tmp/kernel" "$cache"
  (cd "$tmp/kernel" && apt-get download -q "$pkg") >"$tmp/kernel.log" 2>&1 \
    || { tail -n 20 "$tmp/kernel.log" >&2; die "apt-get download $pkg failed (no network?)"; }
  deb="$(ls "$tmp/kernel"/*.deb)"
  dpkg -x "$deb" "$tmp/kernel/x" || die "dpkg -x $deb failed"
  part="$cache/$abi.part"
  rm -rf "$part"
  mkdir -p "$part/modules"
  cp "$tmp/kernel/x/boot/vmlinuz-$abi" "$part/vmlinuz" || die "no boot/vmlinuz-$abi in $pkg"
  mdir="$tmp/kernel/x/lib/modules/$abi"
  cp "$mdir/modules.builtin" "$part/modules.builtin" || die "no modules.builtin in $pkg"
  for m in "${modules[@]}"; do
    f="$(find "$mdir/kernel" -name "$m.ko" -o -name "$m.ko.xz" | head -n1)"
    if [ -z "$f" ]; then
      grep -q "/$m\.ko$" "$mdir/modules.builtin" || die "module $m is neither in $pkg nor built in"
      continue
    fi
    case "$f" in
      *.xz) xz -dc "$f" >"$part/modules/$m.ko" ;;
      *) cp "$f" "$part/modules/$m.ko" ;;
    esac
  done
  echo "$pkg" >"$part/package"
  touch "$part/.complete"
  rm -rf "$cache/$abi"
  mv "$part" "$cache/$abi"
  rm -rf "$tmp/kernel"
  kdir="$cache/$abi"
  kernel_note="fetched"
fi
abi="$(basename "$kdir")"
t_kernel="$(since "$t0")"

# ---------------------------------------------------------------- the initramfs
t0="$(now)"
ir="$tmp/initramfs"
mkdir -p "$ir/bin" "$ir/dev" "$ir/proc" "$ir/sys" "$ir/host" "$ir/lib/modules"
cp "$busybox" "$ir/bin/busybox"
cp "$kdir"/modules/*.ko "$ir/lib/modules/"
cp "$here/guest-init.sh" "$ir/init"
chmod 755 "$ir/init" "$ir/bin/busybox"
# no cpio on these hosts: busybox's
(cd "$ir" && find . | "$busybox" cpio -o -H newc 2>"$tmp/cpio.log") | gzip -1 >"$tmp/initramfs.gz" \
  || die "could not build the initramfs: $(cat "$tmp/cpio.log")"
t_initramfs="$(since "$t0")"

# ---------------------------------------------------------------- byte-code of the repo's modules
# The project is installed editable and nothing writes its __pycache__ here (PYTHONDONTWRITEBYTECODE
# is usual on these machines), so every guest process would compile hil/ and ecu_sim/ again under
# TCG (~10 s a process). Compiled here (natively, under a second) into a tree the guest lays over
# the repo (overlayfs, read-only): the repo itself is not written to.
t0="$(now)"
"$py" - "$repo" "$tmp/pyc" <<'EOF' || die "could not byte-compile the repo's modules"
import importlib.util, py_compile, sys
from pathlib import Path

repo, out = Path(sys.argv[1]), Path(sys.argv[2])
for top in ("hil", "ecu_sim", "tests"):
    for src in sorted((repo / top).rglob("*.py")):
        cfile = out / Path(importlib.util.cache_from_source(str(src))).relative_to(repo)
        try:
            py_compile.compile(str(src), cfile=str(cfile), doraise=True)
        except py_compile.PyCompileError as exc:  # the guest then compiles (and reports) it itself
            print(f"vcan stage: not byte-compiled: {exc.msg.strip()}", file=sys.stderr)
EOF
t_pyc="$(since "$t0")"

# ---------------------------------------------------------------- boot and run the tests
mkdir -p "$tmp/results" "$tmp/scratch"
cat >"$tmp/guest.env" <<EOF
PYTHON='$py'
REPO='$repo'
PYTEST_TIMEOUT=$((qemu_timeout - 30))
EOF
say "booting $abi under qemu (TCG, timeout ${qemu_timeout} s); tests/vcan with $py"
t0="$(now)"
: >"$tmp/console.log"
# -cpu max: the default qemu64 CPU lacks SSE4.2/AVX2, and numpy's wheels die on it with SIGILL
timeout -k 10 "$qemu_timeout" qemu-system-x86_64 -accel tcg -cpu max -smp 2 -m 2048 \
  -nographic -serial stdio -monitor none -nic none -no-reboot \
  -kernel "$kdir/vmlinuz" -initrd "$tmp/initramfs.gz" \
  -append "console=ttyS0 panic=-1 quiet hil_vcan_run=$tmp" \
  -virtfs "local,path=/,mount_tag=hostroot,security_model=none,readonly=on,multidevs=remap" \
  -virtfs "local,path=$tmp/results,mount_tag=results,security_model=none" \
  </dev/null >"$tmp/console.log" 2>&1 &
qpid=$!
tail -n +1 -f --pid="$qpid" "$tmp/console.log" | sed -u -e 's/\x1b\[[0-9;?]*[a-zA-Z]//g; s/\x1bc//g; s/\r$//; s/.*\r//; s/^/  guest| /' &
streampid=$!
qrc=0
wait "$qpid" || qrc=$?
qpid=""
wait "$streampid" || true
streampid=""
t_qemu="$(since "$t0")"

# ---------------------------------------------------------------- judge and summarise
[ "$qrc" -ne 124 ] && [ "$qrc" -ne 137 ] || die "qemu did not finish within ${qemu_timeout} s (killed by its timeout)"
[ "$qrc" -eq 0 ] || die "qemu exited with $qrc (see the guest console above)"
[ ! -f "$tmp/results/guest-error" ] || die "the guest could not run the tests: $(cat "$tmp/results/guest-error")"
[ -f "$tmp/results/rc" ] || die "the guest ended without writing a result (see the guest console above)"
ready="$(sed -n 's/.*vcan guest \[\([0-9.]*\) s\]: vcan0 up.*/\1/p' "$tmp/console.log" | head -n1)"
judged=0
"$py" - "$tmp/results" "$(cat "$tmp/results/rc")" <<EOF || judged=$?
import json, sys
import xml.etree.ElementTree as ET
from pathlib import Path

results, rc = Path(sys.argv[1]), int(sys.argv[2])
print()
print("vcan stage: summary")
print(f"  kernel         $abi (Debian linux-image, $kernel_note; cache $cache)")
print(f"  setup          packages $t_install s, kernel $t_kernel s, initramfs $t_initramfs s, byte-code $t_pyc s")
print(f"  guest          ready for the tests after ${ready:-?} s; qemu ran $t_qemu s in all (timeout $qemu_timeout s)")
counts = {"tests": 0, "failures": 0, "errors": 0, "skipped": 0}
xfailed = []
junit = results / "junit.xml"
if junit.is_file():
    root = ET.parse(junit).getroot()
    suites = [root] if root.tag == "testsuite" else list(root.iter("testsuite"))
    for suite in suites:
        for key in counts:
            counts[key] += int(suite.get(key, 0))
    for case in root.iter("testcase"):
        state = "passed"
        for tag, label in (("failure", "FAILED"), ("error", "ERROR"), ("skipped", "SKIPPED")):
            found = case.find(tag)
            if found is not None:
                state = label
                if tag == "skipped" and found.get("type") == "pytest.xfail":
                    state = "xfail (known gap)"
                    xfailed.append((case.get("name"), found.get("message", "")))
        print(f"  test           {case.get('name'):<58} {float(case.get('time', 0)):6.1f} s  {state}")
    duration = sum(float(s.get("time", 0)) for s in suites)
else:
    duration = float("nan")
skipped = counts["skipped"] - len(xfailed)
passed = counts["tests"] - counts["failures"] - counts["errors"] - counts["skipped"]
print(f"  tests          {counts['tests']} run: {passed} passed, {counts['failures']} failed, "
      f"{counts['errors']} errors, {skipped} skipped, {len(xfailed)} expected failures (strict xfail) "
      f"in {duration:.1f} s (pytest exit {rc})")
for name, reason in xfailed:
    print(f"  known gap      {name}: {reason}")
figures = results / "figures.jsonl"
if figures.is_file():
    for line in figures.read_text().splitlines():
        f = json.loads(line)
        print(f"  figure         {f['name']}: {f['value']} {f['unit']}".rstrip())
ok = (rc == 0 and junit.is_file() and counts["tests"] > 0 and counts["failures"] == counts["errors"] == 0
      and skipped == 0 and passed > 0)
print(f"  result         {'PASS' if ok else 'FAIL'}")
sys.exit(0 if ok else 1)
EOF
say "stage took $(since "$t_stage") s"
[ "$judged" -eq 0 ] || die "the tests inside the guest did not all pass (see above)"
exit 0
