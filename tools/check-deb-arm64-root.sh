#!/usr/bin/env bash
# Installs the arm64 package into a Debian arm64 root under QEMU, as apt would on the Jetson,
# and runs the installed binary there. Slow (debootstrap's second stage runs under emulation)
# and it needs binfmt_misc, so CI leaves it out; docs/deployment.md reports its last run.
#
#   tools/check-deb-arm64-root.sh dist/gazepilot_0.1.0_arm64.deb [ROOT]   (ROOT: /tmp/arm64root)
set -euo pipefail
deb=$(realpath "${1:?usage: $0 PACKAGE.deb [ROOT]}")
root=${2:-/tmp/arm64root}

# arm64 executables run through qemu-aarch64-static by binfmt_misc, registered by this (F:
# fixed, so inside the chroot too).
"$(dirname "$0")/cross-aarch64.sh" binfmt
if [ ! -x "$root/usr/bin/dpkg" ]; then
  command -v debootstrap >/dev/null || apt-get install -y -qq debootstrap >/dev/null
  debootstrap --arch=arm64 --variant=minbase --include=adduser bookworm "$root" \
    http://deb.debian.org/debian
fi

cp "$deb" "$root/tmp/"
chroot "$root" dpkg -i "/tmp/$(basename "$deb")"
chroot "$root" id gazepilot
chroot "$root" /usr/bin/gazepilot --version
chroot "$root" /usr/bin/gazepilot check-config /etc/gazepilot/flight.toml
echo "installed and ran in the arm64 root $root"
