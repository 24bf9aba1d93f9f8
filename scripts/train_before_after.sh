#!/usr/bin/env bash
# Two builds of the trainer side by side: the weights after 50 steps (train_weights, both
# stages, compared tensor by tensor with scripts/compare_weights.py) and the demo configs'
# seconds per step with their breakdown (bench_train), the two builds alternated:
#
#   git worktree add /tmp/before-src <commit>
#   (cd /tmp/before-src && cargo build --release -p flowhoi-train --example train_weights --example bench_train)
#   mkdir -p /tmp/before && cp /tmp/before-src/target/release/examples/{train_weights,bench_train} /tmp/before/
#   cargo build --release -p flowhoi-train --example train_weights --example bench_train
#   BEFORE=/tmp/before ROUNDS=2 bash scripts/train_before_after.sh
#
# Needs a procedural dataset (DATA, default target/synth: `flowhoi synth --out target/synth`)
# and numpy + safetensors for the comparison (`pip install numpy safetensors`).
set -euo pipefail
cd "$(dirname "$0")/.."
before=${BEFORE:?set BEFORE to the directory of the earlier build's train_weights and bench_train}
after=${AFTER:-target/release/examples}
data=${DATA:-target/synth}
rounds=${ROUNDS:-2}
python=${PYTHON:-python3}
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
for stage in grasp interaction; do
  "$before/train_weights" "$data" "$stage" 50 "$tmp/before-$stage.safetensors" >/dev/null
  "$after/train_weights" "$data" "$stage" 50 "$tmp/after-$stage.safetensors" >/dev/null
  echo "weights $stage $("$python" scripts/compare_weights.py "$tmp/before-$stage.safetensors" "$tmp/after-$stage.safetensors")"
done
# The demo configs' model (configs/demo_*.toml): latent 128, feed-forward 256, 4 layers, batch 32.
for r in $(seq "$rounds"); do
  for stage in grasp interaction; do
    echo "before $stage r$r $("$before/bench_train" "$data" "$stage" 128 256 4 32 10 2>/dev/null | tail -1)"
    echo "after $stage r$r $("$after/bench_train" "$data" "$stage" 128 256 4 32 10 2>/dev/null | tail -1)"
  done
done
