#!/usr/bin/env bash
# Runs one mission as a docker compose team (map-server, drone, walker containers) and
# exits with the walker's status. Usage: docker/run-team.sh [OUT_DIR]
# Environment: TANDEM_SCENARIO, TANDEM_SEED, TANDEM_MODE, TANDEM_RATE, TANDEM_IMAGE, and
# TANDEM_PROJECT (the compose project name, for docker/faults.sh; default tandem-<pid>).
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
export TANDEM_OUT="$(mkdir -p "${1:-$here/out}" && cd "${1:-$here/out}" && pwd)"
# Start simulated time a few seconds ahead so every container is up at t = 0.
export TANDEM_EPOCH="$(( $(date +%s) + 5 ))"
# The Compose plugin where installed, else the standalone docker-compose (Debian's).
if docker compose version >/dev/null 2>&1; then compose=(docker compose); else compose=(docker-compose); fi
project="${TANDEM_PROJECT:-tandem-$$}"
echo "compose project: $project (faults: docker/faults.sh $project drop walker 10)" >&2
compose+=(-f "$here/compose.yaml" -p "$project")
trap '"${compose[@]}" down -v --remove-orphans >/dev/null 2>&1 || true' EXIT
"${compose[@]}" up -d
status="$(docker wait "$("${compose[@]}" ps -q walker)")"
"${compose[@]}" logs --no-color walker | tail -20
exit "$status"
