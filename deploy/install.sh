#!/usr/bin/env bash
# Installs aod on the cell PC (run as root from the repository after
# `cargo build --release --features realsense`). Idempotent; never overwrites an edited config.
#   /usr/local/bin/aod           the binary
#   /etc/aod/config/             a copy of config/ (cell.toml, scenarios/, ...)
#   /etc/aod/models/aod.onnx     the detector (cell.toml names ../models/aod.onnx)
#   /etc/systemd/system/         aod.service, aod-stage@.service, aod-stages.target, aod-mock-ur.service
set -euo pipefail
cd "$(dirname "$0")/.."
bin=target/release/aod
[[ -x $bin ]] || { echo "build first: cargo build --release --features realsense" >&2; exit 1; }
id aod >/dev/null 2>&1 || useradd --system --home-dir /var/lib/aod --shell /usr/sbin/nologin aod
for g in video plugdev; do getent group "$g" >/dev/null && usermod -aG "$g" aod; done
install -m 0755 "$bin" /usr/local/bin/aod
install -d -m 0755 /etc/aod/config /etc/aod/models
if [[ ! -e /etc/aod/config/cell.toml ]]; then
    cp -r config/. /etc/aod/config/
    echo "edit /etc/aod/config/cell.toml for this cell (robot IP, hand-eye, workspace)"
fi
if [[ -e models/aod.onnx && ! -e /etc/aod/models/aod.onnx ]]; then
    install -m 0644 models/aod.onnx /etc/aod/models/aod.onnx
fi
install -m 0644 deploy/systemd/aod.service deploy/systemd/aod-stage@.service \
    deploy/systemd/aod-stages.target deploy/systemd/aod-mock-ur.service /etc/systemd/system/
install -d /etc/systemd/system/aod-stage@capture.service.d
install -m 0644 deploy/systemd/aod-stage@capture.service.d/cpu.conf \
    /etc/systemd/system/aod-stage@capture.service.d/
install -m 0644 deploy/limits/aod.conf /etc/security/limits.d/aod.conf
install -m 0644 deploy/tmpfiles/aod.conf /etc/tmpfiles.d/aod.conf
systemd-tmpfiles --create /etc/tmpfiles.d/aod.conf
systemctl daemon-reload
echo "installed. Check the cell:  sudo -u aod ORT_DYLIB_PATH=... aod check --config /etc/aod/config/cell.toml"
echo "then:                       systemctl start aod.service   (or: systemctl start aod-stages.target)"
