#!/usr/bin/env bash
# Packages a built gazepilot as a Debian package with dpkg-deb:
#
#   tools/package-deb.sh ARCH BINARY [OUT_DIR]     e.g. arm64 target-aarch64/.../gazepilot dist
#
# The package holds the binary (/usr/bin), the systemd unit (not enabled: the pilot decides when
# the drone flies), /etc/gazepilot/flight.toml as a conffile (a local edit survives upgrades),
# the PX4 parameter files under /usr/share/gazepilot/px4, and makes a `gazepilot` system user in
# the dialout (serial) and video (camera) groups.
set -euo pipefail
cd "$(dirname "$0")/.."

arch=${1:?usage: $0 ARCH BINARY [OUT_DIR]}
binary=${2:?usage: $0 ARCH BINARY [OUT_DIR]}
out=${3:-dist}
case $arch in arm64|amd64) ;; *) echo "ARCH $arch: expected arm64 or amd64" >&2; exit 2 ;; esac
[ -x "$binary" ] || { echo "BINARY $binary: no such executable" >&2; exit 2; }
version=$(sed -n 's/^version = "\(.*\)"/\1/p' Cargo.toml | head -n1)

root=$(mktemp -d)
trap 'rm -rf "$root"' EXIT
install -D -m 0755 "$binary" "$root/usr/bin/gazepilot"
# A release build keeps line tables for backtraces; the package ships the stripped binary.
strip_tool=strip
[ "$arch" = arm64 ] && [ "$(uname -m)" != aarch64 ] && strip_tool=aarch64-linux-gnu-strip
file "$binary" | grep -q "not stripped" && "$strip_tool" "$root/usr/bin/gazepilot"
# The flight build is static; a dynamically linked one needs the C library.
depends=adduser
file "$binary" | grep -q "dynamically linked" && depends="adduser, libc6"
install -d "$root/lib/systemd/system"
sed 's|/usr/local/bin/gazepilot|/usr/bin/gazepilot|g; s|^# Install: .*|# Installed by the gazepilot package.|' \
  firmware-config/gazepilot.service >"$root/lib/systemd/system/gazepilot.service"
install -D -m 0644 firmware-config/flight.toml "$root/etc/gazepilot/flight.toml"
for params in firmware-config/px4/*.params; do
  install -D -m 0644 "$params" "$root/usr/share/gazepilot/px4/$(basename "$params")"
done
install -D -m 0644 README.md "$root/usr/share/doc/gazepilot/README.md"
install -D -m 0644 docs/deployment.md "$root/usr/share/doc/gazepilot/deployment.md"

install -d "$root/DEBIAN"
cat >"$root/DEBIAN/control" <<EOF
Package: gazepilot
Version: $version
Architecture: $arch
Maintainer: gazepilot developers <gazepilot@users.noreply.github.com>
Section: misc
Priority: optional
Depends: $depends
Installed-Size: $(du -sk "$root" | cut -f1)
Description: flight-side runtime that gives a drone human-like visual attention
 A camera thread feeds GazeLNN (embedded, run by tract), a policy thread turns the predicted
 human scanpath, the depth image and the vehicle state into velocity, yaw-rate and gimbal
 setpoints, sent to PX4 over MAVLink and to Feetech SCS servos over serial. Statically linked.
EOF
echo /etc/gazepilot/flight.toml >"$root/DEBIAN/conffiles"
cat >"$root/DEBIAN/postinst" <<'EOF'
#!/bin/sh
set -e
if [ "$1" = configure ]; then
  if ! getent passwd gazepilot >/dev/null; then
    adduser --system --group --no-create-home --home /nonexistent gazepilot >/dev/null
  fi
  adduser gazepilot dialout >/dev/null
  adduser gazepilot video >/dev/null
  if [ -d /run/systemd/system ]; then
    systemctl daemon-reload || true
  fi
fi
EOF
chmod 0755 "$root/DEBIAN/postinst"

mkdir -p "$out"
deb="$out/gazepilot_${version}_${arch}.deb"
dpkg-deb --root-owner-group --build "$root" "$deb" >/dev/null
echo "$deb: $(stat -c %s "$deb") bytes"
dpkg-deb --contents "$deb" | awk '{print $6}'
