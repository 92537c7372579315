#!/usr/bin/env bash
# The flight target: builds the static, stripped aarch64 `gazepilot` (embedded model included)
# with Debian's rustc and cross linker, runs its tests under QEMU, checks that it predicts the
# x86-64 build's fixations, and packages it as a .deb.
#
#   tools/cross-aarch64.sh [build|test|agree|goal|package|binfmt|all]   (default: all)
#
# `goal` (not part of `all`: about 25 minutes under QEMU on 2 cores) flies the whole default
# mission on both architectures and checks that the aarch64 flight reaches the goal as the same
# flight.
#
# Installs what is missing from Debian (as root, as on the project's machines): rustc-web 1.96
# with its arm64 standard library, gcc-aarch64-linux-gnu, qemu-user-static. rustup's toolchain
# stays first on PATH for everything else; only this build uses RUSTC=/usr/bin/rustc, in its own
# target folder (target-aarch64), so the two never share artefacts.
set -euo pipefail
cd "$(dirname "$0")/.."

TARGET=aarch64-unknown-linux-gnu
PROFILE=flight
TARGET_DIR=target-aarch64
BINARY=$TARGET_DIR/$TARGET/$PROFILE/gazepilot

# cargo for aarch64 only; the x86-64 build (`agree`) keeps rustup's rustc and target/.
xcargo() {
  RUSTC=/usr/bin/rustc CARGO_TARGET_DIR=$TARGET_DIR \
    CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_LINKER=aarch64-linux-gnu-gcc \
    CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_RUSTFLAGS="-C target-feature=+crt-static" \
    CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_RUNNER="qemu-aarch64-static -L /usr/aarch64-linux-gnu" \
    cargo "$@"
}

step() { printf '\n== %s (%s)\n' "$1" "$(date -u +%H:%M:%S)"; }

# Tests start the gazepilot binary as a child process: an aarch64 executable, which the kernel
# hands to qemu-aarch64-static once binfmt_misc knows it (F: fixed, so also in a chroot).
ensure_binfmt() {
  [ -e /proc/sys/fs/binfmt_misc/qemu-aarch64 ] && return
  mountpoint -q /proc/sys/fs/binfmt_misc ||
    mount -t binfmt_misc binfmt_misc /proc/sys/fs/binfmt_misc
  cat /usr/lib/binfmt.d/qemu-aarch64.conf >/proc/sys/fs/binfmt_misc/register
}

install_missing() {
  local wanted=(rustc-web libstd-rust-web-dev:arm64 gcc-aarch64-linux-gnu qemu-user-static)
  local missing=()
  for pkg in "${wanted[@]}"; do
    dpkg -s "$pkg" >/dev/null 2>&1 || missing+=("$pkg")
  done
  [ ${#missing[@]} -eq 0 ] && return
  step "installing ${missing[*]}"
  dpkg --print-foreign-architectures | grep -qx arm64 || dpkg --add-architecture arm64
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${missing[@]}" >/dev/null
}

build() {
  step "cross-building $BINARY"
  xcargo build --profile "$PROFILE" --target "$TARGET"
  file "$BINARY" | grep -q "statically linked" || { file "$BINARY"; echo "not static" >&2; exit 1; }
  # The profile's strip leaves the static C library's symbol table; binutils removes it.
  aarch64-linux-gnu-strip "$BINARY"
  echo "gazepilot for $TARGET: $(stat -c %s "$BINARY") bytes, static, stripped"
  qemu-aarch64-static "$BINARY" --version
}

# Under QEMU: the library's unit tests, the GazeLNN parity and predict tests, and the config
# files. The simulator's tests, the loopback and pty tests fly whole missions and take minutes
# natively; they stay on x86-64, and `agree` flies one short lock-step mission on both.
run_tests() {
  step "tests for $TARGET under QEMU"
  xcargo test --profile "$PROFILE" --target "$TARGET" --lib --test attention --test config_files
}

agree() {
  step "predict on both architectures"
  cargo build --release --quiet
  local dir
  dir=$(mktemp -d)
  target/release/gazepilot predict assets/osie-samples/*.jpg --out "$dir/x86_64" >"$dir/x86_64.jsonl"
  qemu-aarch64-static "$BINARY" predict assets/osie-samples/*.jpg --out "$dir/aarch64" \
    >"$dir/aarch64.jsonl"
  python3 tools/same_fixations.py "$dir/x86_64.jsonl" "$dir/aarch64.jsonl"
  # A short lock-step flight on both: the flight core, the MAVLink decoder, the offboard state
  # machine and the SCS driver, in memory (the SIL executor's pty needs the TCGETS2 ioctl, which
  # qemu-user-static 7.2 lacks, so it stays on the real target).
  step "a lock-step sim flight on both architectures"
  target/release/gazepilot sim --seconds 4 --json >"$dir/x86_64-sim.json"
  qemu-aarch64-static "$BINARY" sim --seconds 4 --json --record "$dir/aarch64.mcap" \
    >"$dir/aarch64-sim.json"
  python3 tools/same_flight.py "$dir/x86_64-sim.json" "$dir/aarch64-sim.json"
  # The aarch64 flight's recording, replayed by the x86-64 build: every tick's outputs and
  # every GazeLNN scanpath the same, bit for bit (docs/recording.md).
  step "the aarch64 recording replayed on x86-64"
  target/release/gazepilot replay "$dir/aarch64.mcap"
}

goal() {
  step "the default mission to its goal on both architectures"
  cargo build --release --quiet
  local dir
  dir=$(mktemp -d)
  target/release/gazepilot sim --json >"$dir/x86_64-sim.json"
  qemu-aarch64-static "$BINARY" sim --json >"$dir/aarch64-sim.json"
  python3 - "$dir/aarch64-sim.json" <<'PY'
import json, sys
flight = json.load(open(sys.argv[1]))
if not flight["goal_reached"]:
    sys.exit(f"the aarch64 flight did not reach the goal: {flight}")
print(f"aarch64: goal reached in {flight['time_s']:.1f} s, PX4 in {flight['px4_mode_at_end']} at the end")
PY
  python3 tools/same_flight.py "$dir/x86_64-sim.json" "$dir/aarch64-sim.json"
}

package() {
  step "Debian packages"
  tools/package-deb.sh arm64 "$BINARY"
}

what=${1:-all}
install_missing
ensure_binfmt
case $what in
  build) build ;;
  test) run_tests ;;
  agree) agree ;;
  goal) goal ;;
  package) package ;;
  binfmt) ;;
  all) build; run_tests; agree; package ;;
  *) echo "usage: $0 [build|test|agree|goal|package|binfmt|all]" >&2; exit 2 ;;
esac
