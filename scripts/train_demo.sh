#!/usr/bin/env bash
# Reproduces the embedded demo models (crates/flowhoi/assets/demo) on a CPU:
#   1. the procedural training set (2000 sequences, seed 2026),
#   2. the grasp model (configs/demo_grasp.toml) and the interaction model
#      (configs/demo_interaction.toml),
#   3. the compact half-float copies and the demo inputs (a held-out "pour from the mug").
# Every step is deterministic (seeded); on a 2-core machine it takes about 80 minutes.
#
#   scripts/train_demo.sh [OUT] [--force]
#
# OUT (default target/demo) receives grasp/, interaction/ and inputs.json. A directory that
# already holds any of them is refused unless --force is given; to replace the embedded
# copies, name crates/flowhoi/assets/demo with --force.
set -euo pipefail
cd "$(dirname "$0")/.."
out=target/demo
force=0
for a in "$@"; do
  case "$a" in
    --force) force=1 ;;
    -*) echo "unknown option $a (usage: scripts/train_demo.sh [OUT] [--force])" >&2; exit 2 ;;
    *) out="$a" ;;
  esac
done
if [ "$force" = 0 ]; then
  for item in grasp interaction inputs.json; do
    if [ -e "$out/$item" ]; then
      echo "$out/$item exists; pass --force to replace it" >&2
      exit 1
    fi
  done
fi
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
mkdir -p "$out"
target/release/examples/pack_demo "$(last grasp)" "$(last interaction)" target/synth "$out"
echo "wrote $out"
