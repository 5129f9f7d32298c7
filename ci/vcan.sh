#!/usr/bin/env bash
# Gets virtual SocketCAN interfaces (vcan0, vcan1; CAN FD capable) and runs a
# command where they exist. See ci/README.md.
#
#   ci/vcan.sh [--allow-no-vcan] [--] [COMMAND...]
#   ci/vcan.sh --build-only              build the suite, list its binaries
#   ci/vcan.sh --suite-tests             print the suite's test target names
#   ci/vcan.sh [--allow-no-vcan] --run-built   run the binaries listed by --build-only
#
# Without COMMAND it builds the vcan suite on the host (VCAN_SUITE below) and
# runs its test binaries. --build-only and --run-built split the two, so the
# suite can be built before other work and run beside it (ci/test.sh runs
# vcan_commission in a guest while the host suite runs); with --run-built,
# VCAN_SELECT / VCAN_EXCLUDE (space-separated test target names) pick binaries. Where the running kernel has vcan (a commissioning
# crew's Linux box, `sudo ci/vcan.sh`) the interfaces are made natively.
# Elsewhere (CI kernels built without CAN) the command runs inside a
# User-Mode Linux guest that mounts the host root read-only through hostfs,
# or, where UML fails, a QEMU guest that shares it read-only over 9p.
#
# Knobs (environment):
#   VCAN_BACKEND   auto (default: native, else uml, else qemu) | native | uml | qemu
#   VCAN_TIMEOUT   seconds the guest may run before it is killed (default 1200)
#   VCAN_MEM       guest memory (default 2G)
#   VCAN_CACHE_DIR where the UML shim, the QEMU kernel and the --build-only list
#                  are kept (default target/vcan)
#   VCAN_SELECT, VCAN_EXCLUDE  with --run-built: only / all but these test targets
#   CI             when "true", failing to get vcan is always an error
#
# The same file is the guest's init (it notices it runs as PID 1).
set -uo pipefail

# ---------------------------------------------------------------------------
# The vcan suite: its test targets, each `test = false` in its crate's
# Cargo.toml (`cargo test` never runs them); they are built with the whole
# workspace's feature set, so nothing is compiled twice, and run in this order
# where vcan exists. Add new vcan test targets here.
VCAN_SUITE=(
  vcan_smoke       # bpc-drivers: the kernel's frames, filters, interfaces
  vcan_conformance # bpc-drivers: the transport conformance checks on kernel SocketCAN
  vcan_drivers     # bpc-drivers: the drivers against scripted boards
  vcan_real_bus    # bpc-drivers: vcan2's real transmit queue (ENOBUFS), candump logs by can-utils
  vcan_bench       # bpc-harness: the virtual bench's devices over vcan0
  vcan_realtime    # bpc-harness: bpc sim serve --realtime under a bus slower than its stream
  vcan_commission  # bpc-harness: bpc commission against bpc sim serve, two processes
  vcan_daqd        # bpc-daqd: the service against bpc sim serve --realtime (runs target/<profile>/bpc)
)
# Interfaces made for the suite, and their settings (CAN FD needs mtu 72).
VCAN_IFACES=(vcan0 vcan1 vcan2)
VCAN_MTU=72
VCAN_TXQUEUELEN=10000
# vcan2 has a real can0's transmit queue: txqueuelen 10 in front of a link
# that drains at a bus's pace (netem: 1 Mbit/s of frame bytes, at most 10
# frames queued), so a sender that outpaces it gets ENOBUFS from the kernel as
# on hardware. vcan alone never fills its queue (its transmit is immediate).
VCAN_SHAPED_IFACE=vcan2
VCAN_SHAPED_TXQUEUELEN=10
VCAN_SHAPED_QDISC=(netem rate 1mbit limit 10)
# Socket receive buffers inside the guest: vcan drops frames to a lagging
# reader under the default limits.
VCAN_RMEM_BYTES=16777216
# Variables handed from the caller into the guest.
VCAN_PASS_ENV=(PATH HOME USER LANG LC_ALL TERM TMPDIR CI CARGO_HOME RUSTUP_HOME
  RUSTUP_TOOLCHAIN CARGO_TARGET_DIR RUST_BACKTRACE RUST_LOG RUST_TEST_THREADS
  RUST_MIN_STACK PROPTEST_CASES NO_COLOR CARGO_TERM_COLOR)
# ---------------------------------------------------------------------------

# ip, modprobe and depmod live in sbin, which a caller's PATH may lack.
for d in /usr/local/sbin /usr/sbin /sbin; do
  case ":$PATH:" in *":$d:"*) ;; *) PATH="$PATH:$d" ;; esac
done
export PATH

SELF="$(readlink -f "${BASH_SOURCE[0]}")"
REPO="$(dirname "$(dirname "$SELF")")"

say() { printf 'vcan.sh: %s\n' "$*" >&2; }
die() { say "error: $*"; exit 1; }

# Makes (or reuses) the interfaces on the running kernel. Returns non-zero,
# with the reason on stderr, when this kernel cannot have vcan.
native_vcan_up() {
  local ifc created=()
  if ! ip link show "${VCAN_IFACES[0]}" >/dev/null 2>&1; then
    modprobe vcan 2>/dev/null || true
  fi
  for ifc in "${VCAN_IFACES[@]}"; do
    if ! ip link show "$ifc" >/dev/null 2>&1; then
      if ! ip link add dev "$ifc" type vcan 2>/dev/null; then
        say "no native vcan: this kernel cannot create $ifc (no vcan support, or not root)"
        local c
        for c in "${created[@]}"; do ip link delete "$c" 2>/dev/null; done
        return 1
      fi
      created+=("$ifc")
    fi
    # Interfaces that are already up for CAN FD (made by an admin, maybe in
    # use) are left alone; others are configured, which needs root.
    if ! vcan_ready "$ifc"; then
      ip link set dev "$ifc" down 2>/dev/null || true
      ip link set dev "$ifc" mtu "$VCAN_MTU" txqueuelen "$(vcan_txqueuelen "$ifc")" 2>/dev/null || true
      ip link set dev "$ifc" up 2>/dev/null || true
    fi
    if [ "$ifc" = "$VCAN_SHAPED_IFACE" ] && ! vcan_shaped "$ifc"; then
      ip link set dev "$ifc" txqueuelen "$VCAN_SHAPED_TXQUEUELEN" 2>/dev/null || true
      tc qdisc replace dev "$ifc" root "${VCAN_SHAPED_QDISC[@]}" 2>/dev/null || true
    fi
    if ! vcan_ready "$ifc"; then
      say "$ifc exists but could not be set up for CAN FD (mtu $VCAN_MTU, up); run as root"
      return 1
    fi
    if [ "$ifc" = "$VCAN_SHAPED_IFACE" ] && ! vcan_shaped "$ifc"; then
      say "$ifc could not get txqueuelen $VCAN_SHAPED_TXQUEUELEN and the qdisc '${VCAN_SHAPED_QDISC[*]}' (needs root, tc and sch_netem)"
      return 1
    fi
  done
  NATIVE_CREATED=("${created[@]}")
  return 0
}

# The txqueuelen interface $1 gets.
vcan_txqueuelen() {
  if [ "$1" = "$VCAN_SHAPED_IFACE" ]; then echo "$VCAN_SHAPED_TXQUEUELEN"; else echo "$VCAN_TXQUEUELEN"; fi
}

# Whether interface $1 has the real-sized transmit queue (txqueuelen and qdisc).
vcan_shaped() {
  ip link show "$1" 2>/dev/null | grep -q " qlen $VCAN_SHAPED_TXQUEUELEN\($\| \)" &&
    tc qdisc show dev "$1" 2>/dev/null | grep -q "netem .*limit $VCAN_SHAPED_TXQUEUELEN .*rate"
}

# Whether interface $1 is up with the CAN FD mtu.
vcan_ready() {
  ip link show "$1" 2>/dev/null | grep -q "[<,]UP[,>].* mtu $VCAN_MTU "
}

# Prints the evidence that real kernel vcan is used.
report_vcan() {
  local ifc
  echo "==> kernel: $(uname -a)"
  for ifc in "${VCAN_IFACES[@]}"; do
    echo "==> ip -details link show $ifc"
    ip -details link show "$ifc"
  done
  echo "==> tc qdisc show dev $VCAN_SHAPED_IFACE"
  tc qdisc show dev "$VCAN_SHAPED_IFACE"
}

# Runs each test binary given; fails if any fails or none is given.
run_test_binaries() {
  [ "$#" -gt 0 ] || die "the vcan suite has no test binaries"
  local bin failed=0 color=auto
  # In a guest the console is a terminal whatever the host's output is.
  case "${VCAN_HOST_TTY:-}" in 1) color=always ;; 0) color=never ;; esac
  for bin in "$@"; do
    echo "==> vcan suite: $bin"
    "$bin" --color "$color" || { failed=1; say "FAILED: $bin"; }
  done
  return "$failed"
}

# Runs cargo in the repository. Under `sudo` it builds as the invoking user
# (through a login shell, for their PATH), so target/ stays theirs.
cargo_as_caller() {
  if [ "$(id -u)" -eq 0 ] && [ -n "${SUDO_USER:-}" ] && [ "$SUDO_USER" != root ]; then
    sudo -u "$SUDO_USER" -H bash -lc 'cd "$1" && shift && cargo "$@"' cargo "$REPO" "$@"
  else
    command -v cargo >/dev/null || die "cargo not found: the vcan suite is built with cargo"
    (cd "$REPO" && cargo "$@")
  fi
}

# Builds the vcan suite on the host; sets SUITE_BINS to its test executables,
# in VCAN_SUITE's order.
build_suite() {
  local t out args=() bin name
  for t in "${VCAN_SUITE[@]}"; do args+=(--test "$t"); done
  say "building: cargo test --workspace --no-run ${args[*]}"
  out="$(cargo_as_caller test --locked --workspace --no-run "${args[@]}" --message-format=json-render-diagnostics)" ||
    die "building the vcan suite failed"
  # Only test executables ("test":true in the profile): an integration test's
  # build also produces its crate's binaries, which are not tests.
  out="$(printf '%s\n' "$out" | grep '"reason":"compiler-artifact"' | grep '"profile":{[^}]*"test":true' |
    grep -o '"executable":"[^"]*"' | sed 's/^"executable":"//; s/"$//')" || true
  SUITE_BINS=()
  for t in "${VCAN_SUITE[@]}"; do
    while read -r bin; do
      [ -n "$bin" ] || continue
      name="$(basename "$bin")"
      [ "${name%-*}" = "$t" ] && SUITE_BINS+=("$bin")
    done <<<"$out"
  done
  [ "${#SUITE_BINS[@]}" -eq "${#VCAN_SUITE[@]}" ] ||
    die "the vcan suite built ${#SUITE_BINS[@]} of its ${#VCAN_SUITE[@]} test binaries"
}

# ---------------------------------------------------------------------------
# Guest side: this script is PID 1 of the guest (UML, or QEMU after the
# initramfs switched to the host root).
guest_main() {
  export PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin
  local work rc=1 arg args
  GUEST_BACKEND=uml
  GUEST_MODS=/usr/lib/uml/modules
  mountpoint -q /proc || mount -t proc proc /proc
  read -r -a args </proc/cmdline
  for arg in "${args[@]}"; do
    case "$arg" in
      bpc_vcan_work=*) work="${arg#bpc_vcan_work=}" ;;
      bpc_vcan_backend=*) GUEST_BACKEND="${arg#bpc_vcan_backend=}" ;;
      bpc_vcan_mods=*) GUEST_MODS="${arg#bpc_vcan_mods=}" ;;
    esac
  done
  if [ -z "${work:-}" ]; then
    echo "vcan guest: no bpc_vcan_work= on the kernel command line" >&2
    echo o >/proc/sysrq-trigger
    exit 1
  fi
  if ! guest_setup "$work"; then
    echo "vcan guest: setting up the guest failed (see above)" >&2
  else
    # shellcheck disable=SC1091 # written by the host side
    . "$work/env"
    PATH="$PATH:/usr/local/sbin:/usr/sbin:/sbin"
    [ -n "${GUEST_TMPDIR:-}" ] && export TMPDIR="$GUEST_TMPDIR"
    if cd "$VCAN_CWD"; then
      report_vcan
      echo "==> running in the guest: ${VCAN_CMD[*]}"
      : >"$work/started"
      "${VCAN_CMD[@]}"
      rc=$?
    fi
  fi
  echo "$rc" >"$work/status"
  sync
  echo o >/proc/sysrq-trigger
  sleep 10 # the power-off is asynchronous; PID 1 must not exit first
}

# Mounts host directory $2, shared under tag $1, read-write at the same path.
share_mount() {
  case "$GUEST_BACKEND" in
    uml) mount -t hostfs -o "$2" hostfs "$2" ;;
    qemu) mount -t 9p -o trans=virtio,version=9p2000.L,msize=262144,cache=mmap "$1" "$2" ;;
  esac
}

guest_setup() {
  local work="$1" kver mods="$GUEST_MODS" d i=0
  mountpoint -q /sys || mount -t sysfs sys /sys
  mountpoint -q /dev || mount -t devtmpfs dev /dev
  mkdir -p /dev/pts /dev/shm
  [ -e /dev/fd ] || ln -s /proc/self/fd /dev/fd
  [ -e /dev/stdin ] || ln -s /proc/self/fd/0 /dev/stdin
  [ -e /dev/stdout ] || ln -s /proc/self/fd/1 /dev/stdout
  [ -e /dev/stderr ] || ln -s /proc/self/fd/2 /dev/stderr
  mount -t devpts devpts /dev/pts
  mount -t tmpfs -o mode=1777 shm /dev/shm
  mount -t tmpfs -o mode=0755 run /run
  stty -onlcr 2>/dev/null || true
  kver="$(uname -r)"
  if [ -d /lib/modules ]; then
    mount --bind "$mods" /lib/modules
    modprobe() { command modprobe "$@"; }
  else
    # Host without /lib/modules (not made by a non-root caller): load through
    # an alternative root so explicit loads still work.
    mkdir -p /run/mod-root/lib/modules
    mount --bind "$mods" /run/mod-root/lib/modules
    modprobe() { command modprobe -d /run/mod-root "$@"; }
  fi
  [ -d "$mods/$kver" ] || { echo "vcan guest: no modules for kernel $kver in $mods" >&2; return 1; }
  for d in can can-raw can-bcm can-gw vcan vxcan sch_netem overlay; do
    modprobe "$d" || { [ "$d" = overlay ] || return 1; }
  done
  # /tmp keeps the host's files (binaries may live there) but takes writes in memory.
  mkdir -p /run/tmp-ovl/upper /run/tmp-ovl/work
  if ! mount -t overlay -o lowerdir=/tmp,upperdir=/run/tmp-ovl/upper,workdir=/run/tmp-ovl/work overlay /tmp; then
    GUEST_TMPDIR="$work/tmp"
  fi
  # Directories the command may write to, shared with the host.
  while IFS= read -r d; do
    [ -n "$d" ] && [ -d "$d" ] && share_mount "rw$i" "$d"
    i=$((i + 1))
  done <"$work/rw-dirs"
  # Last, so that no other mount hides it: the status file goes here.
  share_mount work "$work" || { echo "vcan guest: cannot mount $work" >&2; return 1; }
  if [ -n "${GUEST_TMPDIR:-}" ]; then
    echo "vcan guest: no overlay on /tmp; TMPDIR=$GUEST_TMPDIR" >&2
    mkdir -p "$GUEST_TMPDIR"
  fi
  echo "$VCAN_RMEM_BYTES" >/proc/sys/net/core/rmem_max
  echo "$VCAN_RMEM_BYTES" >/proc/sys/net/core/rmem_default
  echo "$VCAN_RMEM_BYTES" >/proc/sys/net/core/wmem_max
  ip link set dev lo up
  hostname bpc-vcan 2>/dev/null || true
  native_vcan_up
}

# ---------------------------------------------------------------------------
# Host side.

# Installs Debian packages that are missing (root only).
apt_install() {
  [ "$(id -u)" -eq 0 ] || { say "need root to install: $*"; return 1; }
  command -v apt-get >/dev/null || { say "no apt-get to install: $*"; return 1; }
  say "installing: $*"
  export DEBIAN_FRONTEND=noninteractive
  local opts=(-y -qq --no-install-recommends -o DPkg::Lock::Timeout=300)
  if ! apt-get install "${opts[@]}" "$@" >/dev/null 2>&1; then
    apt-get update -qq >/dev/null 2>&1 || say "apt-get update failed"
    apt-get install "${opts[@]}" "$@" >/dev/null ||
      { say "apt-get install $* failed"; return 1; }
  fi
}

# Makes sure the host (which is also the guest's root) has what the guest needs.
uml_prepare() {
  local need=()
  command -v linux.uml >/dev/null || need+=(user-mode-linux)
  command -v ip >/dev/null || need+=(iproute2)
  command -v modprobe >/dev/null || need+=(kmod)
  command -v mountpoint >/dev/null || need+=(util-linux)
  command -v cc >/dev/null || need+=(gcc libc6-dev)
  # candump/cansend: the vcan suite's candump log test (vcan_real_bus).
  command -v candump >/dev/null || need+=(can-utils)
  if [ "${#need[@]}" -gt 0 ]; then
    apt_install "${need[@]}" || return 1
  fi
  command -v linux.uml >/dev/null || { say "linux.uml not found after install"; return 1; }
  uml_build_shim || return 1
  # The guest mounts its module tree on /lib/modules, which must exist.
  if [ ! -d /lib/modules ] && [ "$(id -u)" -eq 0 ]; then mkdir -p /lib/modules; fi
  return 0
}

# Builds ci/uml-xstate-shim.c (see there why) into UML_SHIM unless up to date.
uml_build_shim() {
  local src="$REPO/ci/uml-xstate-shim.c" dir="${VCAN_CACHE_DIR:-$REPO/target/vcan}"
  UML_SHIM="$dir/uml-xstate-shim.so"
  [ -f "$UML_SHIM" ] && [ "$UML_SHIM" -nt "$src" ] && return 0
  mkdir -p "$dir" || return 1
  cc -shared -fPIC -O2 -Wall -o "$UML_SHIM.tmp" "$src" -ldl ||
    { say "building the UML xstate shim failed"; return 1; }
  mv "$UML_SHIM.tmp" "$UML_SHIM"
}

# Resolves the current Debian kernel through the linux-image-amd64 metapackage,
# unpacks it (not installed) into the cache and builds a busybox initramfs that
# loads virtio/9p and switches to the host root shared read-only over 9p.
# Sets QEMU_KERNEL, QEMU_INITRD, QEMU_MODS.
qemu_prepare() {
  local need=() pkg kdir kver tmp m
  command -v qemu-system-x86_64 >/dev/null || need+=(qemu-system-x86)
  command -v cpio >/dev/null || need+=(cpio)
  [ -x /bin/busybox ] && ! ldd /bin/busybox >/dev/null 2>&1 || need+=(busybox-static)
  command -v ip >/dev/null || need+=(iproute2)
  command -v depmod >/dev/null || need+=(kmod)
  command -v mountpoint >/dev/null || need+=(util-linux)
  command -v candump >/dev/null || need+=(can-utils)
  if [ "${#need[@]}" -gt 0 ]; then
    apt_install "${need[@]}" || return 1
  fi
  pkg="$(qemu_kernel_package)"
  if [ -z "$pkg" ]; then
    apt-get update -qq >/dev/null 2>&1
    pkg="$(qemu_kernel_package)"
  fi
  [ -n "$pkg" ] || { say "cannot resolve linux-image-amd64 to a kernel package"; return 1; }
  # The suffix names the initramfs layout: bump it when qemu_initramfs_init changes.
  kdir="${VCAN_CACHE_DIR:-$REPO/target/vcan}/qemu/$pkg-r2"
  if [ ! -f "$kdir/.complete" ]; then
    say "fetching kernel $pkg (unpacked into $kdir, not installed)"
    rm -rf "$kdir" && mkdir -p "$kdir/deb" || return 1
    (cd "$kdir/deb" && apt-get download -qq "$pkg" >/dev/null 2>&1) ||
      { say "apt-get download $pkg failed"; return 1; }
    dpkg-deb -x "$kdir"/deb/*.deb "$kdir/root" || return 1
    rm -rf "$kdir/deb"
    kver="$(ls "$kdir/root/lib/modules")"
    depmod -b "$kdir/root" "$kver" || return 1
    tmp="$kdir/initramfs"
    mkdir -p "$tmp/bin" "$tmp/mods" || return 1
    cp /bin/busybox "$tmp/bin/busybox"
    modprobe -d "$kdir/root" -S "$kver" -a --show-depends virtio_pci 9pnet_virtio 9p |
      awk '$1 == "insmod" && !seen[$2]++ { print $2 }' | while read -r m; do
        cp "$m" "$tmp/mods/" && basename "$m" >>"$tmp/mods/order"
      done
    grep -q '^9p.ko$' "$tmp/mods/order" || { say "initramfs: 9p modules not found"; return 1; }
    qemu_initramfs_init >"$tmp/init"
    chmod 755 "$tmp/init"
    (cd "$tmp" && find . | cpio -o -H newc --quiet | gzip -1) >"$kdir/initramfs.cpio.gz" || return 1
    touch "$kdir/.complete"
  fi
  QEMU_KERNEL="$(ls "$kdir"/root/boot/vmlinuz-*)"
  QEMU_INITRD="$kdir/initramfs.cpio.gz"
  QEMU_MODS="$kdir/root/lib/modules"
  [ -f "$QEMU_KERNEL" ] || { say "no kernel image in $kdir"; return 1; }
  if [ ! -d /lib/modules ] && [ "$(id -u)" -eq 0 ]; then mkdir -p /lib/modules; fi
  return 0
}

qemu_kernel_package() {
  apt-cache depends linux-image-amd64 2>/dev/null |
    sed -n 's/^ *Depends: \(linux-image-[0-9][^ ]*\)$/\1/p' | head -n 1
}

# The initramfs's /init (busybox): 9p modules, host root, then this script.
qemu_initramfs_init() {
  cat <<'INIT'
#!/bin/busybox sh
/bin/busybox mkdir -p /proc /dev /newroot
/bin/busybox mount -t proc proc /proc
/bin/busybox mount -t devtmpfs dev /dev
for m in $(/bin/busybox cat /mods/order); do
  /bin/busybox insmod "/mods/$m" || echo "initramfs: insmod $m failed"
done
self=
for arg in $(/bin/busybox cat /proc/cmdline); do
  case "$arg" in bpc_vcan_self=*) self="${arg#bpc_vcan_self=}" ;; esac
done
/bin/busybox mount -t 9p -o trans=virtio,version=9p2000.L,msize=262144,cache=loose,ro hostroot /newroot ||
  { echo "initramfs: cannot mount the host root over 9p"; /bin/busybox poweroff -f; }
/bin/busybox umount /proc
/bin/busybox umount /dev
exec /bin/busybox switch_root /newroot "$self"
INIT
}

# Writes the work dir's env (caller's environment, cwd, command) and rw-dirs.
guest_work_prepare() {
  local work="$1" v host_tty=0
  shift
  [ -t 1 ] && host_tty=1
  {
    for v in "${VCAN_PASS_ENV[@]}"; do
      [ -n "${!v+x}" ] && printf 'export %s=%q\n' "$v" "${!v}"
    done
    printf 'VCAN_CWD=%q\n' "$PWD"
    printf 'export VCAN_HOST_TTY=%s\n' "$host_tty"
    printf 'VCAN_CMD=('
    printf '%q ' "$@"
    printf ')\n'
  } >"$work/env"
  {
    [ "$PWD" != / ] && echo "$PWD"
    echo "${CARGO_HOME:-${HOME:-/root}/.cargo}"
  } >"$work/rw-dirs"
}

# Runs "$@" in a guest ($1: uml or qemu); returns the command's exit status.
# Sets GUEST_BOOT_FAILED=1 when the guest never got to start the command.
guest_run() {
  local backend="$1" work rc timeout_s="${VCAN_TIMEOUT:-1200}" mem="${VCAN_MEM:-2G}" name
  local args=() i=0 d
  shift
  GUEST_BOOT_FAILED=0
  work="$(mktemp -d "${TMPDIR:-/tmp}/bpc-vcan.XXXXXX")" || return 1
  chmod 755 "$work"
  mkdir -p "$work/vm"
  guest_work_prepare "$work" "$@"
  case "$backend" in
    uml)
      name="User-Mode Linux $(linux.uml --version 2>/dev/null)"
      say "booting $name (mem=$mem, timeout ${timeout_s}s)"
      # UML keeps its memory image in TMPDIR; that must be writable and not noexec.
      TMPDIR="$work/vm" LD_PRELOAD="$UML_SHIM" timeout -k 10 "$timeout_s" linux.uml \
        mem="$mem" root=/dev/root rootfstype=hostfs rootflags=/ ro \
        init="$SELF" bpc_vcan_work="$work" \
        con0=null,fd:1 con=null ssl=null quiet </dev/null 2>"$work/vm.log"
      rc=$?
      ;;
    qemu)
      name="QEMU (software emulation) with $(basename "$QEMU_KERNEL")"
      args=(-fsdev "local,id=hostroot,path=/,security_model=none,readonly=on,multidevs=remap"
        -device "virtio-9p-pci,fsdev=hostroot,mount_tag=hostroot"
        -fsdev "local,id=work,path=$work,security_model=none"
        -device "virtio-9p-pci,fsdev=work,mount_tag=work")
      while IFS= read -r d; do
        [ -n "$d" ] && [ -d "$d" ] && args+=(
          -fsdev "local,id=rw$i,path=$d,security_model=none,multidevs=remap"
          -device "virtio-9p-pci,fsdev=rw$i,mount_tag=rw$i")
        i=$((i + 1))
      done <"$work/rw-dirs"
      say "booting $name (mem=$mem, 2 CPUs, timeout ${timeout_s}s)"
      timeout -k 10 "$timeout_s" qemu-system-x86_64 -accel tcg -cpu max -smp 2 -m "$mem" \
        -display none -monitor none -serial stdio -no-reboot \
        -kernel "$QEMU_KERNEL" -initrd "$QEMU_INITRD" \
        -append "console=ttyS0 quiet panic=-1 rdinit=/init bpc_vcan_backend=qemu bpc_vcan_self=$SELF bpc_vcan_work=$work bpc_vcan_mods=$QEMU_MODS" \
        "${args[@]}" </dev/null 2>"$work/vm.log"
      rc=$?
      ;;
  esac
  if [ -f "$work/status" ]; then
    rc="$(cat "$work/status")"
  else
    say "the guest's own messages (stderr of the VM), last 40 lines:"
    grep -v "^setup_one_line failed" "$work/vm.log" | tail -n 40 >&2
    if [ "$rc" -eq 124 ] || [ "$rc" -eq 137 ]; then
      say "the guest did not finish within ${timeout_s}s (VCAN_TIMEOUT) and was killed"
      rc=124
    else
      say "the guest stopped (exit $rc) without reporting the command's exit status"
      rc=1
    fi
  fi
  [ -f "$work/started" ] || GUEST_BOOT_FAILED=1
  rm -rf "$work"
  say "$name: command exited $rc"
  return "$rc"
}

# The test binaries listed by --build-only, filtered by VCAN_SELECT and
# VCAN_EXCLUDE (test target names: a binary is `<name>-<hash>`).
built_suite() {
  local list="${VCAN_CACHE_DIR:-$REPO/target/vcan}/suite-bins" bin name keep t
  [ -s "$list" ] || die "no vcan suite built: run ci/vcan.sh --build-only first ($list missing)"
  SUITE_BINS=()
  while read -r bin; do
    [ -x "$bin" ] || die "$bin (listed in $list) is gone: build the suite again"
    name="$(basename "$bin")"
    name="${name%-*}"
    keep=1
    if [ -n "${VCAN_SELECT:-}" ]; then
      keep=0
      for t in $VCAN_SELECT; do [ "$t" = "$name" ] && keep=1; done
    fi
    for t in ${VCAN_EXCLUDE:-}; do [ "$t" = "$name" ] && keep=0; done
    [ "$keep" = 1 ] && SUITE_BINS+=("$bin")
  done <"$list"
  [ "${#SUITE_BINS[@]}" -gt 0 ] || die "VCAN_SELECT='${VCAN_SELECT:-}' VCAN_EXCLUDE='${VCAN_EXCLUDE:-}' leave no test binary of $list"
}

host_main() {
  local allow_no_vcan=0 backend="${VCAN_BACKEND:-auto}" rc run_built=0 list
  while [ "$#" -gt 0 ]; do
    case "$1" in
      --allow-no-vcan) allow_no_vcan=1; shift ;;
      --build-only)
        build_suite
        list="${VCAN_CACHE_DIR:-$REPO/target/vcan}/suite-bins"
        mkdir -p "$(dirname "$list")"
        printf '%s\n' "${SUITE_BINS[@]}" >"$list"
        say "built ${#SUITE_BINS[@]} test binaries, listed in $list"
        return 0
        ;;
      --run-built) run_built=1; shift ;;
      --suite-tests) printf '%s\n' "${VCAN_SUITE[@]}"; return 0 ;;
      --) shift; break ;;
      -h|--help) sed -n '2,/^# The same file/p' "$SELF"; exit 0 ;;
      *) break ;;
    esac
  done
  if [ "$run_built" = 1 ]; then
    [ "$#" -eq 0 ] || die "--run-built takes no command"
    built_suite
    set -- bash "$SELF" --run-test-binaries "${SUITE_BINS[@]}"
  elif [ "$#" -eq 0 ]; then
    build_suite
    set -- bash "$SELF" --run-test-binaries "${SUITE_BINS[@]}"
  fi

  if [ "$backend" = auto ] || [ "$backend" = native ]; then
    NATIVE_CREATED=()
    if native_vcan_up; then
      say "using native vcan on this kernel"
      report_vcan
      # Native interfaces are shared by every run on this kernel (guests have
      # their own): runs started side by side (ci/test.sh) take turns.
      local lock="${VCAN_CACHE_DIR:-$REPO/target/vcan}/native.lock"
      mkdir -p "$(dirname "$lock")"
      exec 9>"$lock"
      flock 9 || die "cannot lock $lock"
      "$@"
      rc=$?
      exec 9>&-
      for ifc in "${NATIVE_CREATED[@]}"; do ip link delete "$ifc" 2>/dev/null; done
      return "$rc"
    fi
    [ "$backend" = native ] && { no_vcan "$allow_no_vcan" "native vcan was required (VCAN_BACKEND=native)"; return; }
  fi
  if [ "$backend" = auto ] || [ "$backend" = uml ]; then
    if uml_prepare; then
      guest_run uml "$@"
      rc=$?
      [ "$GUEST_BOOT_FAILED" = 1 ] && [ "$backend" = auto ] || return "$rc"
      say "the User-Mode Linux guest failed before the command ran; trying QEMU"
    else
      say "User-Mode Linux is not available"
    fi
  fi
  if [ "$backend" = auto ] || [ "$backend" = qemu ]; then
    if qemu_prepare; then
      guest_run qemu "$@"
      return
    fi
    say "QEMU is not available"
  fi
  no_vcan "$allow_no_vcan" "tried: $backend"
}

no_vcan() {
  local allow="$1" why="$2"
  say "no vcan: the running kernel cannot make vcan interfaces and no VM could be had; $why"
  if [ "${CI:-}" = true ]; then
    say "CI=true: this is a failure, not a skip"
    return 1
  fi
  if [ "$allow" -eq 1 ]; then
    say "--allow-no-vcan given: skipping the vcan suite"
    return 0
  fi
  say "pass --allow-no-vcan to skip on a machine without vcan"
  return 1
}

if [ "$$" -eq 1 ]; then
  guest_main
elif [ "${1:-}" = --run-test-binaries ]; then
  shift
  run_test_binaries "$@"
else
  host_main "$@"
fi
