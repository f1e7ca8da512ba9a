#!/usr/bin/env bash
# Runs the vcan tests (tests/tests/vcan.rs) against a real kernel CAN stack: a stock Debian
# kernel booted under qemu (software emulation, no KVM needed) with can, can-raw, can-dev and
# vcan, vcan0 up with CAN FD (mtu 72), tmpfs on /dev/shm and /tmp for iceoryx2, the process
# binaries and the deploy/ files the processes read.
#
#   tests/vcan/run-in-qemu.sh [-- TEST-FILTER...]
#
# The binaries are the ones `cargo test --workspace` builds (the test profile), so after it
# this builds nothing new; they run in the guest with the host's shared libraries beside them.
# The guest's verdict line decides the exit status; qemu's own does not. Work files (the
# kernel package, apt lists, the initramfs, the console log) are kept in $VCAN_WORK
# (default target/vcan-qemu) for the next run.
#
# Needs root for apt-get on a machine without qemu-system-x86 and busybox-static.
set -euo pipefail
cd "$(dirname "$0")/../.."
ROOT=$(pwd)
WORK=${VCAN_WORK:-$ROOT/target/vcan-qemu}
mkdir -p "$WORK"
filter=()
if [ "${1:-}" = "--" ]; then shift; filter=("$@"); fi
say() { echo "vcan-qemu: $*"; }
t0=$(date +%s)

# 1. qemu and a static busybox. Debian's qemu from bookworm-backports: bookworm's own
#    qemu-system-x86 (7.2) breaks a newer qemu-utils where one is installed. The backports
#    entry reuses the mirror of the machine's debian.sources and lives in a private apt
#    directory, so the machine's own apt sources are untouched.
APT=()
PIN=()
mirror=$(awk '/^URIs:/{print $2; exit}' /etc/apt/sources.list.d/debian.sources 2>/dev/null || true)
if [ -n "$mirror" ]; then
    mkdir -p "$WORK/apt/parts" "$WORK/apt/lists/partial"
    cp /etc/apt/sources.list.d/debian.sources "$WORK/apt/parts/"
    printf 'Types: deb\nURIs: %s\nSuites: bookworm-backports\nComponents: main\nSigned-By: /usr/share/keyrings/debian-archive-keyring.gpg\n' \
        "$mirror" >"$WORK/apt/parts/backports.sources"
    APT=(-o Dir::Etc::SourceList=/dev/null -o Dir::Etc::SourceParts="$WORK/apt/parts"
        -o Dir::State::Lists="$WORK/apt/lists")
    PIN=(-t bookworm-backports)
fi
apt_updated=no
apt_update() {
    if [ $apt_updated = no ]; then
        apt-get "${APT[@]}" update -qq
        apt_updated=yes
    fi
}
if ! command -v qemu-system-x86_64 >/dev/null || ! dpkg -s busybox-static >/dev/null 2>&1; then
    say "installing qemu-system-x86 and busybox-static"
    apt_update
    DEBIAN_FRONTEND=noninteractive apt-get "${APT[@]}" install -y -qq --no-install-recommends \
        "${PIN[@]}" qemu-system-x86 busybox-static >/dev/null
fi

# 2. Debian's current kernel (what linux-image-amd64 points at): extracted, not installed.
deb=$(ls "$WORK"/deb/linux-image-*_amd64.deb 2>/dev/null | head -1 || true)
if [ -z "$deb" ]; then
    apt_update
    kpkg=$(apt-cache "${APT[@]}" depends linux-image-amd64 | awk '/Depends: linux-image-[0-9]/{print $2; exit}')
    [ -n "$kpkg" ] || { say "no kernel package found"; exit 1; }
    say "downloading $kpkg"
    mkdir -p "$WORK/deb"
    (cd "$WORK/deb" && apt-get "${APT[@]}" download "$kpkg" >/dev/null)
    deb=$(ls "$WORK"/deb/linux-image-*_amd64.deb | head -1)
fi
kver=$(basename "$deb" | sed 's/^linux-image-\(.*\)_.*_amd64\.deb$/\1/')
if [ ! -f "$WORK/kernel/boot/vmlinuz-$kver" ]; then
    rm -rf "$WORK/kernel"
    mkdir -p "$WORK/kernel"
    dpkg-deb --fsys-tarfile "$deb" | tar -x -C "$WORK/kernel" --wildcards "./boot/vmlinuz-$kver" \
        '*/net/can/can.ko*' '*/net/can/can-raw.ko*' '*/net/can/dev/can-dev.ko*' '*/net/can/vcan.ko*'
fi
kmod="$WORK/kernel/lib/modules/$kver/kernel"

# 3. The binaries: the processes (as the system tests' binary() builds them) and the vcan
#    test file, both in the test profile.
if [ -n "${VCAN_TEST_EXE:-}" ]; then
    # prebuilt (e.g. static) binaries: the test executable and the directory of the processes
    test_exe=$VCAN_TEST_EXE
    bin_dir=${VCAN_BIN_DIR:?VCAN_BIN_DIR: the directory of the process binaries}
else
    say "building the process binaries and the tests (test profile: nothing new after cargo test --workspace)"
    # every binary and test of the workspace, as the first test command builds them (and as
    # the system tests build the binaries): selecting packages would unify dependency
    # features differently and compile them again
    cargo build --profile test --workspace --bins --tests --quiet
    test_exe=$(cargo test --workspace --no-run --quiet --message-format=json |
        sed -n 's/.*"executable":"\([^"]*\/vcan-[0-9a-f]*\)".*/\1/p' | tail -1)
    bin_dir=$(dirname "$(dirname "$test_exe")")
fi
[ -x "$test_exe" ] || { say "no vcan test binary"; exit 1; }

# 4. The initramfs: busybox, the modules, the binaries (without debug info) and the shared
#    libraries they link, the deploy/ files.
R="$WORK/rootfs"
rm -rf "$R"
mkdir -p "$R"/{bin,proc,sys,dev,tmp,lib/modules,anthrob/bin}
cp /bin/busybox "$R/bin/"
for m in net/can/can net/can/can-raw drivers/net/can/dev/can-dev drivers/net/can/vcan; do
    src=$(ls "$kmod/$m".ko* | head -1)
    case "$src" in
        *.xz) xz -dc "$src" >"$R/lib/modules/$(basename "$m").ko" ;;
        *.zst) zstd -qdc "$src" >"$R/lib/modules/$(basename "$m").ko" ;;
        *) cp "$src" "$R/lib/modules/$(basename "$m").ko" ;;
    esac
done
exes=()
for b in sim can-gateway planner observer controller muscle-node; do
    strip --strip-debug -o "$R/anthrob/bin/$b" "$bin_dir/$b"
    exes+=("$R/anthrob/bin/$b")
done
strip --strip-debug -o "$R/anthrob/bin/vcan-tests" "$test_exe"
exes+=("$R/anthrob/bin/vcan-tests")
for lib in $(ldd "${exes[@]}" 2>/dev/null | awk '/=> \//{print $3} /^\t\/.*ld-linux/{print $1}' | sort -u); do
    mkdir -p "$R$(dirname "$lib")"
    cp -L "$lib" "$R$lib"
done
# the dynamic loader is also looked up under /lib64
[ -e "$R/lib64" ] || ln -s lib "$R/lib64"
cp -r deploy "$R/anthrob/"
cat >"$R/init" <<'INIT'
#!/bin/busybox sh
/bin/busybox --install -s /bin
mount -t proc proc /proc
mount -t sysfs sysfs /sys
mount -t devtmpfs devtmpfs /dev
mkdir -p /dev/shm
mount -t tmpfs -o size=1024m tmpfs /dev/shm
mount -t tmpfs -o size=256m tmpfs /tmp
for m in can can-raw can-dev vcan; do insmod /lib/modules/$m.ko; done
ip link add dev vcan0 type vcan
ip link set vcan0 mtu 72
ip link set up vcan0
cd /anthrob
echo "guest: $(uname -r), $(nproc) cpus, $(awk '/MemTotal/{print $2}' /proc/meminfo) kB, vcan0 mtu $(cat /sys/class/net/vcan0/mtu)"
ANTHROB_ROOT=/anthrob ANTHROB_BIN_DIR=/anthrob/bin CAN_TEST_IFACE=vcan0 \
    /anthrob/bin/vcan-tests --ignored --test-threads=1 --nocapture FILTER
echo "VCAN-VERDICT=$?"
poweroff -f
INIT
sed -i "s|FILTER|${filter[*]:-}|" "$R/init"
chmod +x "$R/init"
(cd "$R" && find . | /bin/busybox cpio -o -H newc 2>/dev/null | gzip -1 >"$WORK/initramfs.gz")
t1=$(date +%s)
say "prepared in $((t1 - t0)) s (initramfs $(du -h "$WORK/initramfs.gz" | cut -f1)); booting $kver"

# 5. Boot under TCG, the serial console to the log; the guest's verdict decides.
log="$WORK/console.log"
timeout "${VCAN_TIMEOUT:-1500}" qemu-system-x86_64 -accel tcg -cpu max -m 2048 -smp 2 \
    -nographic -nic none -no-reboot \
    -kernel "$WORK/kernel/boot/vmlinuz-$kver" -initrd "$WORK/initramfs.gz" \
    -append 'console=ttyS0 panic=-1 quiet' </dev/null | tr -d '\r' | tee "$log" |
    sed -n '/guest: /,/^VCAN-VERDICT/p' || true
t2=$(date +%s)
say "boot and tests: $((t2 - t1)) s; total $((t2 - t0)) s"
if ! grep -q '^VCAN-VERDICT=0$' "$log"; then
    tail -40 "$log"
    say "FAILED (console log: $log)"
    exit 1
fi
say "passed"
