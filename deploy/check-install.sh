#!/usr/bin/env bash
# Checks the deployment files: every unit passes `systemd-analyze verify`, install.sh puts
# everything where it says into a temporary prefix, a second run changes nothing, and a dry
# run writes nothing. Run after `cargo build --release --workspace`; CI runs it.
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
command -v systemd-analyze >/dev/null || { echo "check-install: systemd-analyze missing (apt-get install systemd)" >&2; exit 1; }
root=$(mktemp -d)
trap 'rm -rf "$root"' EXIT
fail() { echo "check-install: $*" >&2; exit 1; }

"$here/install.sh" --prefix "$root/p" --no-user > "$root/first.log"
for b in servo-daemon plant-emulator tuner-client recorder ethercat-adapter; do
  [ -x "$root/p/bin/$b" ] || fail "binary $b did not land"
done
for u in servo-daemon@.service plant-emulator@.service ethercat-adapter@.service recorder@.service servo.target; do
  f="$root/p/lib/systemd/system/$u"
  [ -f "$f" ] || fail "unit $u did not land"
  if grep -q '/usr/local/bin/' "$f"; then fail "$u still names /usr/local/bin"; fi
  out=$(systemd-analyze verify "$f" 2>&1) || fail "systemd-analyze verify $u: $out"
  [ -z "$out" ] || fail "systemd-analyze verify $u: $out"
done
grep -q "^ExecStart=$root/p/bin/servo-daemon --config $root/p/etc/servo/%i.servo.toml" "$root/p/lib/systemd/system/servo-daemon@.service" \
  || fail "servo-daemon@.service does not start the installed daemon"
for key in Type=notify WatchdogSec= CPUSchedulingPolicy=fifo CPUSchedulingPriority= CPUAffinity= LimitRTPRIO= LimitMEMLOCK=infinity RemoveIPC=no Restart=on-failure StartLimitBurst= User=servo; do
  grep -q "^$key" "$root/p/lib/systemd/system/servo-daemon@.service" || fail "servo-daemon@.service lacks $key"
done
for key in AmbientCapabilities=CAP_NET_RAW CapabilityBoundingSet=CAP_NET_RAW CPUSchedulingPolicy=fifo CPUAffinity= User=servo RemoveIPC=no; do
  grep -q "^$key" "$root/p/lib/systemd/system/ethercat-adapter@.service" || fail "ethercat-adapter@.service lacks $key"
done
for c in wafer-x.servo.toml wafer-x.plant.toml wafer-ismc.servo.toml linear-pfvsta.servo.toml; do
  [ -f "$root/p/etc/servo/$c" ] || fail "config $c did not land"
done
[ -f "$root/p/share/doc/servo/HOST.md" ] || fail "HOST.md did not land"

echo "# an operator's edit" >> "$root/p/etc/servo/wafer-x.servo.toml"
"$here/install.sh" --prefix "$root/p" --no-user > "$root/second.log"
if grep -q '^installed' "$root/second.log"; then fail "second run was not a no-op: $(grep '^installed' "$root/second.log")"; fi
tail -n1 "$root/p/etc/servo/wafer-x.servo.toml" | grep -q "operator's edit" || fail "an edited config was overwritten"

"$here/install.sh" --prefix "$root/dry" --no-user --dry-run > "$root/dry.log"
[ ! -e "$root/dry" ] || fail "--dry-run wrote files"
grep -q '^would: install' "$root/dry.log" || fail "--dry-run said nothing"
echo "check-install: units verified, install, re-install and dry run as expected"
