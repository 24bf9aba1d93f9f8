#!/usr/bin/env bash
# Two builds of the sampler benchmarks and PyTorch eager, alternated in one run, for "no
# regression" checks of a change:
#
#   git worktree add /tmp/before <commit>
#   (cd /tmp/before && cargo build --release -p flowhoi-flow --example bench_sampler --example bench_scene)
#   mkdir -p /tmp/before_bin && cp /tmp/before/target/release/examples/bench_{sampler,scene} /tmp/before_bin/
#   cargo build --release -p flowhoi-flow --example bench_sampler --example bench_scene
#   BEFORE=/tmp/before_bin ROUNDS=4 bash scripts/bench_sampler_before_after.sh
#
# Each line is `<which> <what> r<round> <the benchmark's JSON>`: batch 1 (median of 3 after a
# warm-up), the scene model's forward, batch 16 (one 50-step run). Needs `pip install torch`.
set -euo pipefail
cd "$(dirname "$0")/.."
before=${BEFORE:?set BEFORE to the directory of the earlier build's bench_sampler and bench_scene}
after=${AFTER:-target/release/examples}
rounds=${ROUNDS:-4}
python=${PYTHON:-python3}
for r in $(seq "$rounds"); do
  echo "before b1 r$r $("$before/bench_sampler" | tail -1)"
  echo "after b1 r$r $("$after/bench_sampler" | tail -1)"
  echo "torch b1 r$r $("$python" scripts/bench_sampler_torch.py 2>/dev/null | tail -1)"
done
for r in 1 2; do
  echo "before scene r$r $("$before/bench_scene" 2>&1 | tail -1)"
  echo "after scene r$r $("$after/bench_scene" 2>&1 | tail -1)"
  echo "torch scene r$r $("$python" scripts/bench_sampler_torch.py --scene-forward 2>/dev/null | tail -1)"
done
for r in 1 2; do
  b16=(--batch 16 --steps 50 --reps 1 --warmup 0)
  echo "before b16 r$r $("$before/bench_sampler" "${b16[@]}" | tail -1)"
  echo "after b16 r$r $("$after/bench_sampler" "${b16[@]}" | tail -1)"
  echo "torch b16 r$r $("$python" scripts/bench_sampler_torch.py "${b16[@]}" 2>/dev/null | tail -1)"
done
