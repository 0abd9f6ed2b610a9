#!/usr/bin/env bash
# Injects network faults into a running compose team from the host; works from any
# directory, with docker-compose v1 or the compose v2 plugin (containers are found by the
# labels both put on them).
#   docker/faults.sh PROJECT drop SERVICE PERCENT   random packet loss (nftables) in SERVICE's netns
#   docker/faults.sh PROJECT heal SERVICE           remove the loss rule
#   docker/faults.sh PROJECT partition SERVICE SECS disconnect SERVICE from the wlan network for SECS
#   docker/faults.sh PROJECT pause SERVICE SECS     freeze SERVICE's processes for SECS
#   docker/faults.sh PROJECT limit SERVICE RATE     bandwidth limit with tbf, e.g. 1mbit
#   docker/faults.sh PROJECT unlimit SERVICE        remove the bandwidth limit
# The kernel here has no netem; loss uses nftables' `numgen random`.
set -euo pipefail
if [ $# -lt 3 ]; then
  sed -n '2,12p' "$0" >&2
  exit 2
fi
project="$1" action="$2" service="$3"
cid="$(docker ps -q --filter "label=com.docker.compose.project=$project" \
  --filter "label=com.docker.compose.service=$service" | head -n 1)"
if [ -z "$cid" ]; then
  echo "faults.sh: no running container for service '$service' of project '$project'" >&2
  exit 1
fi
pid="$(docker inspect -f '{{.State.Pid}}' "$cid")"
in_ns() { nsenter --net="/proc/$pid/ns/net" "$@"; }
case "$action" in
  drop)
    # "table; delete table" first, so a second `drop` replaces the rule instead of failing.
    in_ns nft -f - <<NFT
table inet tandem_fault
delete table inet tandem_fault
table inet tandem_fault {
  chain input {
    type filter hook input priority 0; policy accept;
    iifname "eth0" numgen random mod 100 < $4 counter drop
  }
  chain output {
    type filter hook output priority 0; policy accept;
    oifname "eth0" numgen random mod 100 < $4 counter drop
  }
}
NFT
    ;;
  heal) printf 'table inet tandem_fault\ndelete table inet tandem_fault\n' | in_ns nft -f - ;;
  partition)
    network="$(docker inspect -f '{{range $k, $v := .NetworkSettings.Networks}}{{$k}} {{end}}' "$cid" | awk '{print $1}')"
    docker network disconnect "$network" "$cid"
    sleep "$4"
    docker network connect --alias "$service" "$network" "$cid" ;;
  pause) docker pause "$cid"; sleep "$4"; docker unpause "$cid" ;;
  limit) in_ns tc qdisc replace dev eth0 root tbf rate "$4" burst 32kbit latency 400ms ;;
  unlimit) in_ns tc qdisc del dev eth0 root 2>/dev/null || true ;;
  *) echo "faults.sh: unknown action $action" >&2; exit 2 ;;
esac
