#!/usr/bin/env bash
# README "Baselines": each class's syndrome preset against its -copy and -fec baselines and
# the genie bound of its schedule, on the evaluation clips, at the channel points.
# Usage: bash scripts/baselines.sh OUTDIR [SEEDS]   (then scripts/baselines_table.py OUTDIR/*.json)
set -euo pipefail
out=${1:?usage: baselines.sh OUTDIR [SEEDS]}
seeds=${2:-10}
D=${MOCAP_DATA:-$(dirname "$0")/../../shared/data/cmu}
mkdir -p "$out"
clips=(--clip "$D/07_05-walk.amc" --clip "$D/131_04-dance.amc" --clip "$D/85_14-neo.bvh")
strategies=default,default-copy,default-fec,interactive,interactive-copy,interactive-fec,paper,duplicate
for point in 0.74/35 0.5/10 0.3/5; do
  mocap-node sim "${clips[@]}" --strategies "$strategies" --loss "${point%/*}" \
    --burst "${point#*/}" --seeds "$seeds" --span --json "$out/${point/\//_}.json"
done
if mocap-node config show live >/dev/null 2>&1 && mocap-node config show live-copy >/dev/null 2>&1; then
  mocap-node sim "${clips[@]}" --strategies live,live-copy,live-fec --loss 0.1 \
    --burst-ms 100 --seeds "$seeds" --span --json "$out/live_0.1_100ms.json"
  mocap-node sim "${clips[@]}" --strategies live,live-copy,live-fec --loss 0.3 \
    --burst 5 --seeds "$seeds" --span --json "$out/live_0.3_5.json"
fi
