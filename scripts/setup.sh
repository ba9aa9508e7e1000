#!/usr/bin/env bash
# Fetches what AOD needs besides crates: the ONNX Runtime shared library from the
# `onnxruntime` wheel on PyPI, into the ignored cache .cache/onnxruntime/.
# Idempotent: does nothing when the library is already there.
set -euo pipefail
cd "$(dirname "$0")/.."
ORT_VERSION=1.31.1
dest=.cache/onnxruntime
lib="$dest/libonnxruntime.so.$ORT_VERSION"
if [ ! -f "$lib" ]; then
  mkdir -p "$dest/wheel"
  python3 -m pip download --quiet --no-deps --only-binary=:all: \
    --platform manylinux_2_27_x86_64 --platform manylinux_2_28_x86_64 --platform manylinux_2_17_x86_64 \
    --python-version 3.11 --implementation cp -d "$dest/wheel" "onnxruntime==$ORT_VERSION"
  whl=$(ls "$dest"/wheel/onnxruntime-"$ORT_VERSION"-*.whl | head -n 1)
  python3 - "$whl" "$dest" <<'PY'
import sys, zipfile, os
whl, dest = sys.argv[1], sys.argv[2]
with zipfile.ZipFile(whl) as z:
    for n in z.namelist():
        base = os.path.basename(n)
        if n.startswith("onnxruntime/capi/libonnxruntime.so"):
            with z.open(n) as src, open(os.path.join(dest, base), "wb") as out:
                out.write(src.read())
PY
  rm -rf "$dest/wheel"
fi
ln -sf "libonnxruntime.so.$ORT_VERSION" "$dest/libonnxruntime.so"
# The study's plots need a TrueType font at run time (nothing is embedded): Debian fonts-dejavu-core.
if [ ! -f /usr/share/fonts/truetype/dejavu/DejaVuSans.ttf ]; then
  { apt-get install -y -q fonts-dejavu-core || { apt-get update -q && apt-get install -y -q fonts-dejavu-core; }; } >&2 \
    || echo "setup: fonts-dejavu-core missing: aod study skips its plots" >&2
fi
echo "$PWD/$dest/libonnxruntime.so"
