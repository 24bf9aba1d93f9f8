#!/usr/bin/env bash
# Reproduces the embedded demo models (crates/flowhoi/assets/demo) on a CPU:
#   1. the procedural training set (2000 sequences, seed 2026),
#   2. the grasp model (configs/demo_grasp.toml) and the interaction model
#      (configs/demo_interaction.toml),
#   3. the compact half-float copies and the demo inputs (a held-out "pour from the mug").
# Every step is deterministic (seeded); on a 2-core machine it takes about 80 minutes.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release -p flowhoi --bin flowhoi -p flowhoi-train --example pack_demo
bin=target/release/flowhoi
[ -f target/synth/manifest.json ] || $bin synth --out target/synth --sequences 2000 --seed 2026
for stage in grasp interaction; do
  if [ -f "target/runs/$stage/state.json" ]; then
    $bin train --resume --out "target/runs/$stage" --quiet
  else
    $bin train --config "configs/demo_$stage.toml" --out "target/runs/$stage" --quiet
  fi
done
last() { ls -d "target/runs/$1/checkpoints"/step-* | sort | tail -1; }
target/release/examples/pack_demo "$(last grasp)" "$(last interaction)" target/synth crates/flowhoi/assets/demo
