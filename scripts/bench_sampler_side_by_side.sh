#!/usr/bin/env bash
# flowhoi's sampler benchmark and the PyTorch side, alternated in one run:
#
#   PYTHON=python3 ROUNDS=3 bash scripts/bench_sampler_side_by_side.sh [--batch N --cfg S --steps N --reps N --warmup N]
#
# Each round runs `bench_sampler` (median of 3 after a warm-up, or of `--reps` after
# `--warmup`) and then `scripts/bench_sampler_torch.py` (the same), and prints one JSON line with both medians and
# their ratio. On a shared machine whose speed drifts by tens of percent from one minute to the
# next, only runs alternated like this compare fairly. Needs `pip install torch` for $PYTHON.
set -euo pipefail
cd "$(dirname "$0")/.."
rounds=${ROUNDS:-3}
python=${PYTHON:-python3}
cargo build --release -p flowhoi-flow --example bench_sampler
for r in $(seq "$rounds"); do
  ours=$(target/release/examples/bench_sampler "$@" | tail -1)
  theirs=$("$python" scripts/bench_sampler_torch.py "$@" 2>/dev/null | tail -1)
  python3 - "$r" "$ours" "$theirs" <<'PY'
import json, sys
r, ours, theirs = int(sys.argv[1]), json.loads(sys.argv[2]), json.loads(sys.argv[3])
print(json.dumps({
    "round": r,
    "flowhoi_s": ours["median_s"],
    "torch_s": round(theirs["median_s"], 3),
    "ratio": round(ours["median_s"] / theirs["median_s"], 3),
    "flowhoi_forward_gflop_per_s": ours.get("interaction_forward_gflop_per_s"),
}))
PY
done
