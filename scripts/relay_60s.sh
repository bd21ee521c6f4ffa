#!/usr/bin/env bash
# Smoke check (not a unit test): 60 s of the paper preset through the loss-injecting relay at
# the paper's 74 % / burst 35, across three processes on loopback. Prints the receiver's own
# statistics; the check is "deadline_misses": 0. Usage: scripts/relay_60s.sh [PRESET] [SECONDS]
set -euo pipefail
preset="${1:-paper}"
secs="${2:-60}"
out="$(mktemp -d)"
a=47311
b=47312
mocap-node recv --link "udp://127.0.0.1:$b" --duration "$((secs + 12))" \
  --stats-json "$out/stats.json" --quiet --ready-file "$out/recv.ready" 2>"$out/recv.log" &
rx=$!
mocap-node relay --listen "udp://127.0.0.1:$a" --forward "udp://127.0.0.1:$b" \
  --loss ge:0.74,35 --seed 1 --duration "$((secs + 12))" --ready-file "$out/relay.ready" \
  2>"$out/relay.log" &
relay=$!
# the sender starts once both links are open (each node writes its ready file then), so the
# relay's seeded loss model sees the whole stream; at most 30 s
for _ in $(seq 300); do
  [[ -e "$out/recv.ready" && -e "$out/relay.ready" ]] && break
  sleep 0.1
done
if [[ ! -e "$out/recv.ready" || ! -e "$out/relay.ready" ]]; then
  cat "$out/recv.log" "$out/relay.log" >&2
  echo "relay_60s: the receiver or the relay was not ready within 30 s" >&2
  kill "$rx" "$relay" 2>/dev/null || true
  exit 1
fi
mocap-node send builtin:flip --link "udp://127.0.0.1:$a" --preset "$preset" --loop \
  --duration "$secs" --quiet 2>"$out/send.log"
wait "$rx" "$relay"
cat "$out/send.log" "$out/relay.log" "$out/recv.log"
python3 -c "import json,sys; s=json.load(open(sys.argv[1])); print(json.dumps({k: s[k] for k in ('frames','deadline_misses','frames_before_config','frame_ms_p50','frame_ms_p99','frame_ms_max','packets_received','keys_received_share','keys_recovered_share')}, indent=1))" "$out/stats.json"
