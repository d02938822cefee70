#!/usr/bin/env bash
# Installs the servo stack: the service user and group, the binaries, the systemd units and
# the example configs. Idempotent: running it again changes nothing that is already right,
# and never overwrites a config an operator has edited.
#
#   deploy/install.sh [--prefix DIR] [--bin-dir DIR] [--dry-run] [--no-user]
#
#   --prefix DIR   install under DIR (default /usr/local). With a prefix other than /usr/local
#                  everything lands below it: DIR/bin, DIR/etc/servo, DIR/lib/systemd/system,
#                  DIR/share/doc/servo (for packaging, tests and trying it out).
#   --bin-dir DIR  where the built binaries are (default: target/release of this checkout, or
#                  of $CARGO_TARGET_DIR;
#                  build them first with `cargo build --release --workspace`).
#   --dry-run      say what would be done, do nothing.
#   --no-user      do not create the service user and group.
set -euo pipefail

here=$(cd "$(dirname "$0")" && pwd)
prefix=/usr/local
bin_dir="${CARGO_TARGET_DIR:-$here/../target}/release"
dry=0
make_user=1
while [ $# -gt 0 ]; do
  case "$1" in
    --prefix) prefix=${2:?--prefix needs a directory}; shift 2 ;;
    --bin-dir) bin_dir=${2:?--bin-dir needs a directory}; shift 2 ;;
    --dry-run) dry=1; shift ;;
    --no-user) make_user=0; shift ;;
    -h|--help) sed -n '2,15p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
    *) echo "install.sh: unknown option $1 (see --help)" >&2; exit 2 ;;
  esac
done

if [ "$prefix" = /usr/local ]; then
  etc=/etc/servo
  unit_dir=/etc/systemd/system
else
  etc="$prefix/etc/servo"
  unit_dir="$prefix/lib/systemd/system"
fi
bin="$prefix/bin"
doc="$prefix/share/doc/servo"
user=servo
binaries=(servo-daemon plant-emulator tuner-client recorder ethercat-adapter)

run() {
  if [ "$dry" = 1 ]; then printf 'would: %s\n' "$*"; else "$@"; fi
}

# Copies $1 to $2 with mode $3 unless $2 already has the same content.
put() {
  if [ -f "$2" ] && cmp -s "$1" "$2"; then return 0; fi
  run install -D -m "$3" "$1" "$2"
  [ "$dry" = 1 ] || echo "installed $2"
}

for b in "${binaries[@]}"; do
  [ -x "$bin_dir/$b" ] || { echo "install.sh: $bin_dir/$b not found: build with 'cargo build --release --workspace' or give --bin-dir" >&2; exit 1; }
done

if [ "$make_user" = 1 ]; then
  if ! getent group "$user" >/dev/null; then run groupadd --system "$user"; fi
  if ! getent passwd "$user" >/dev/null; then
    run useradd --system --gid "$user" --home-dir /var/lib/servo --no-create-home --shell /usr/sbin/nologin "$user"
  fi
fi

for b in "${binaries[@]}"; do
  put "$bin_dir/$b" "$bin/$b" 0755
done

# Units name the binaries and configs by absolute path: point them at this prefix.
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
for u in "$here"/systemd/*.service "$here"/systemd/*.target; do
  sed -e "s#/usr/local/bin/#$bin/#g" -e "s#/etc/servo/#$etc/#g" \
    -e "s#file:///usr/local/share/doc/servo/#file://$doc/#g" "$u" > "$tmp/$(basename "$u")"
  put "$tmp/$(basename "$u")" "$unit_dir/$(basename "$u")" 0644
done

# Example configs: installed once, never over an operator's edits.
for c in "$here"/config/*.toml; do
  dest="$etc/$(basename "$c")"
  if [ -e "$dest" ]; then
    cmp -s "$c" "$dest" || echo "kept $dest (differs from the example; not overwritten)"
  else
    put "$c" "$dest" 0640
  fi
done
# The units read /etc/servo/<axis>.servo.toml and <axis>.plant.toml: the examples' axis.
for pair in "wafer-ismc.servo.toml wafer-x.servo.toml" "wafer.plant.toml wafer-x.plant.toml"; do
  set -- $pair
  [ -e "$etc/$2" ] || put "$here/config/$1" "$etc/$2" 0640
done
if [ "$make_user" = 1 ] && [ "$dry" = 0 ]; then chgrp -R "$user" "$etc" && chmod 0750 "$etc"; fi

put "$here/HOST.md" "$doc/HOST.md" 0644

if [ "$dry" = 0 ] && [ "$unit_dir" = /etc/systemd/system ] && command -v systemctl >/dev/null && [ -d /run/systemd/system ]; then
  systemctl daemon-reload
fi

cat <<EOT
The servo stack is in place ($bin, $etc, $unit_dir).
Next:
  edit $etc/wafer-x.servo.toml and $etc/wafer-x.plant.toml (axis, core, priority, limits, gain envelope)
  systemctl enable plant-emulator@wafer-x servo-daemon@wafer-x recorder@wafer-x
  systemctl start servo.target
  $bin/tuner-client --axis wafer-x status
On a real stage, replace plant-emulator@ by the I/O adapter of your amplifier and interferometer.
Prepare the host first: $doc/HOST.md
EOT
