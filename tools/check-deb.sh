#!/usr/bin/env bash
# Checks a gazepilot .deb as dpkg would install it, without installing it on this machine:
# its control data, the conffile, the unit's paths, and that the unpacked binary validates the
# packaged config and prints its version (under QEMU for arm64).
#
#   tools/check-deb.sh dist/gazepilot_0.1.0_arm64.deb
set -euo pipefail
deb=${1:?usage: $0 PACKAGE.deb}
[ -f "$deb" ] || { echo "$deb: no such package" >&2; exit 2; }
fail() { echo "check-deb: $deb: $*" >&2; exit 1; }

arch=$(dpkg-deb --field "$deb" Architecture)
[ "$(dpkg-deb --field "$deb" Package)" = gazepilot ] || fail "not the gazepilot package"
dpkg-deb --ctrl-tarfile "$deb" | tar -xO ./conffiles | grep -qx /etc/gazepilot/flight.toml \
  || fail "/etc/gazepilot/flight.toml is not a conffile"
dpkg-deb --ctrl-tarfile "$deb" | tar -xO ./postinst | grep -q "adduser gazepilot dialout" \
  || fail "postinst does not add the gazepilot user to dialout"

root=$(mktemp -d)
trap 'rm -rf "$root"' EXIT
dpkg-deb --extract "$deb" "$root"
unit=$root/lib/systemd/system/gazepilot.service
grep -q "^ExecStart=/usr/bin/gazepilot run --config /etc/gazepilot/flight.toml" "$unit" \
  || fail "the unit does not start /usr/bin/gazepilot"
ls "$root"/usr/share/gazepilot/px4/*.params >/dev/null || fail "no PX4 parameter files"

run=()
[ "$arch" = arm64 ] && [ "$(uname -m)" != aarch64 ] && run=(qemu-aarch64-static)
"${run[@]}" "$root/usr/bin/gazepilot" --version | head -n1
"${run[@]}" "$root/usr/bin/gazepilot" check-config "$root/etc/gazepilot/flight.toml" >/dev/null \
  || fail "the packaged binary rejects the packaged config"
echo "check-deb: $deb ($arch) is sound"
