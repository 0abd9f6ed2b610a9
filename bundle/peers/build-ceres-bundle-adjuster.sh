#!/usr/bin/env bash
# Builds Ceres' own `bundle_adjuster` example (Debian's ceres-solver-doc) as the peer of
# the bundle crate's KITTI benchmark. Needs: apt-get install -y libceres-dev ceres-solver-doc
# Usage: build-ceres-bundle-adjuster.sh [OUTPUT_BINARY]
set -euo pipefail
src=/usr/share/doc/ceres-solver-doc/examples
out=${1:-${CARGO_TARGET_DIR:-/tmp}/ceres_bundle_adjuster}
if [[ ! -f $src/bundle_adjuster.cc ]]; then
  echo "missing $src/bundle_adjuster.cc: apt-get install -y libceres-dev ceres-solver-doc" >&2
  exit 1
fi
mkdir -p "$(dirname "$out")"
g++ -O3 -DNDEBUG -std=c++17 -I"$src" -I/usr/include/eigen3 \
  "$src/bundle_adjuster.cc" "$src/bal_problem.cc" \
  -o "$out" -lceres -lgflags -lglog -lpthread
echo "$out"
