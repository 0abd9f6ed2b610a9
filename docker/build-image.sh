#!/usr/bin/env bash
# Builds the `tandem:local` image from local material only: release binaries plus the
# shared libraries they link, on a scratch base (no registry needed).
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
root="$(cd "$here/.." && pwd)"
cargo build --release --manifest-path "$root/Cargo.toml" --bin map-server --bin drone-agent --bin walker-agent
target="${CARGO_TARGET_DIR:-$root/target}/release"
rootfs="$here/rootfs"
rm -rf "$rootfs"
mkdir -p "$rootfs/usr/local/bin" "$rootfs/data" "$rootfs/out" "$rootfs/state" "$rootfs/tmp"
for bin in map-server drone-agent walker-agent; do
  cp "$target/$bin" "$rootfs/usr/local/bin/"
  # Line tables are for debugging on the build machine; the image ships without them.
  strip --strip-unneeded "$rootfs/usr/local/bin/$bin"
  # Every library the binary links, at the same path, plus the dynamic loader.
  ldd "$target/$bin" | awk '/=>/ {print $3} /^[[:space:]]*\/.*ld-linux/ {print $1}' | while read -r lib; do
    [ -n "$lib" ] && [ -e "$lib" ] && cp --parents -L -n "$lib" "$rootfs/"
  done
done
docker build -t "${TANDEM_IMAGE:-tandem:local}" -f "$here/Dockerfile" "$here"
