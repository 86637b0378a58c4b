#!/usr/bin/env bash
# Installs panoptes for packagers and by hand, honouring DESTDIR and PREFIX:
#   cargo build --release --workspace
#   sudo packaging/install.sh                      # into /
#   DESTDIR=/tmp/pkg PREFIX=/usr packaging/install.sh   # into a staging root
# Then (on the target, not in DESTDIR): systemd-sysusers; systemd-tmpfiles --create;
# udevadm control --reload && udevadm trigger; systemctl daemon-reload;
# systemctl enable --now panoptes.
set -euo pipefail
cd "$(dirname "$0")/.."
DESTDIR="${DESTDIR:-}"
PREFIX="${PREFIX:-/usr}"
SYSCONFDIR="${SYSCONFDIR:-/etc}"
PROFILE="${PROFILE:-release}"
TARGET="${PANOPTES_BIN_DIR:-${CARGO_TARGET_DIR:-target}/$PROFILE}"
for bin in panoptesd panoptes; do
    [ -x "$TARGET/$bin" ] || { echo "install.sh: $TARGET/$bin missing: build them first (cargo build --release --workspace, or PROFILE=debug)" >&2; exit 1; }
done
inst() { install -D -m "$1" "$2" "$DESTDIR$3"; }
inst 0755 "$TARGET/panoptesd" "$PREFIX/bin/panoptesd"
inst 0755 "$TARGET/panoptes" "$PREFIX/bin/panoptes"
# The unit names the binaries and the config by absolute path: rewrite them for PREFIX.
unit="$(mktemp)"
sed -e "s#/usr/bin/panoptesd#$PREFIX/bin/panoptesd#g" \
    -e "s#/etc/panoptes/#$SYSCONFDIR/panoptes/#g" systemd/panoptes.service > "$unit"
inst 0644 "$unit" "$PREFIX/lib/systemd/system/panoptes.service"
rm -f "$unit"
inst 0644 systemd/panoptes.sysusers "$PREFIX/lib/sysusers.d/panoptes.conf"
inst 0644 systemd/panoptes.tmpfiles "$PREFIX/lib/tmpfiles.d/panoptes.conf"
inst 0644 systemd/60-panoptes.rules "$PREFIX/lib/udev/rules.d/60-panoptes.rules"
inst 0644 README.md "$PREFIX/share/doc/panoptes/README.md"
inst 0644 config/examples/default.toml "$PREFIX/share/doc/panoptes/examples/default.toml"
# The configuration is the administrator's: never overwrite an existing one.
conf="$DESTDIR$SYSCONFDIR/panoptes/panoptes.toml"
if [ ! -e "$conf" ]; then
    install -D -m 0644 config/examples/default.toml "$conf"
else
    echo "install.sh: keeping existing $conf"
fi
echo "installed into ${DESTDIR:-/} (prefix $PREFIX)"
