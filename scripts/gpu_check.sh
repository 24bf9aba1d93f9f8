#!/usr/bin/env bash
# The GPU checks of flowhoi-train and flowhoi-flow, for a machine with a GPU (run from the
# repository root; needs cargo, and Vulkan/Metal/DX12 drivers for wgpu):
#   1. builds the CLI with the wgpu feature (and cuda with CUDA=1, which needs a network at
#      build time: burn's CUDA runtime downloads an LLVM bundle),
#   2. trains the demo configs (configs/demo_*.toml) for STEPS steps on wgpu and STEPS_CPU on
#      the CPU, on a 200-sequence procedural set, and prints the mean seconds per step of each
#      from the runs' metrics.csv,
#   3. trains the small train_weights model 50 steps on the CPU and on wgpu and compares the
#      weights (scripts/compare_weights.py, needs numpy + safetensors),
#   4. runs flowhoi-flow's fixture tests (dit, sampler, pipeline, scene, checkpoint) with the
#      wgpu feature, where burn's default device is the GPU, so the burn path of every fixture
#      test runs there.
#   5. with two or more GPUs (nvidia-smi -L), the one-vs-two-GPU training test
#      (two_wgpu_devices_train_what_one_does: weights within 1e-5 relative after 5 steps).
# Results go to OUT (default target/gpu_check) and one JSON line per measurement to stdout.
set -euo pipefail
cd "$(dirname "$0")/.."
out=${OUT:-target/gpu_check}
steps=${STEPS:-300}
steps_cpu=${STEPS_CPU:-30}
python=${PYTHON:-python3}
mkdir -p "$out"
features=wgpu
[ "${CUDA:-0}" = 1 ] && features=wgpu,cuda
cargo build --release -p flowhoi --features "$features" --bin flowhoi
cargo build --release -p flowhoi-train --features "flowhoi-train/$features" --example train_weights
bin=target/release/flowhoi
[ -f target/synth200/manifest.json ] || $bin synth --out target/synth200 --sequences 200 --seed 2026
data=$(cd target/synth200 && pwd)
devices=(cpu wgpu)
[ "${CUDA:-0}" = 1 ] && devices+=(cuda)
mean_step() { # the mean of metrics.csv's seconds column, skipping the first (warm-up) row
  awk -F, 'NR > 2 { s += $8; n++ } END { if (n) printf "%.4f", s / n; else print "null" }' "$1"
}
for stage in grasp interaction; do
  for dev in "${devices[@]}"; do
    n=$steps; [ "$dev" = cpu ] && n=$steps_cpu
    cfg="$out/$stage-$dev.toml"
    sed -e "s/^steps = .*/steps = $n/" -e "s#^dir = .*#dir = \"$data\"#" \
        -e "s/^log_every = .*/log_every = 1/" -e "s/^checkpoint_every = .*/checkpoint_every = $n/" \
        "configs/demo_$stage.toml" > "$cfg"
    rm -rf "$out/run-$stage-$dev"
    t0=$(date +%s.%N)
    $bin train --quiet --device "$dev" --config "$cfg" --out "$out/run-$stage-$dev" 2> "$out/$stage-$dev.log"
    t1=$(date +%s.%N)
    echo "{\"check\": \"demo_train\", \"stage\": \"$stage\", \"device\": \"$dev\", \"steps\": $n, \"wall_s\": $(echo "$t1 - $t0" | bc), \"mean_step_s\": $(mean_step "$out/run-$stage-$dev/metrics.csv")}"
  done
done
for dev in "${devices[@]}"; do
  for stage in grasp interaction; do
    target/release/examples/train_weights "$data" "$stage" 50 "$out/weights-$stage-$dev.safetensors" "$dev" > "$out/weights-$stage-$dev.json"
  done
done
for dev in "${devices[@]}"; do
  [ "$dev" = cpu ] && continue
  for stage in grasp interaction; do
    echo "{\"check\": \"weights_vs_cpu\", \"stage\": \"$stage\", \"device\": \"$dev\", \"compare\": $("$python" scripts/compare_weights.py "$out/weights-$stage-cpu.safetensors" "$out/weights-$stage-$dev.safetensors")}"
  done
done
if cargo test --release -p flowhoi-flow --features wgpu --test lib > "$out/flow_wgpu_tests.log" 2>&1; then
  echo "{\"check\": \"flow_fixtures_wgpu\", \"passed\": true, \"summary\": \"$(grep -E '^test result' "$out/flow_wgpu_tests.log" | tail -1)\"}"
else
  echo "{\"check\": \"flow_fixtures_wgpu\", \"passed\": false, \"log\": \"$out/flow_wgpu_tests.log\"}"
fi
gpus=$( (nvidia-smi -L 2>/dev/null || true) | grep -c '^GPU' || true)
if [ "${gpus:-0}" -ge 2 ]; then
  if FLOWHOI_TEST_WGPU=gpus cargo test --release -p flowhoi-train --features wgpu --test lib two_wgpu -- --nocapture > "$out/two_gpus.log" 2>&1; then
    echo "{\"check\": \"data_parallel\", \"gpus\": $gpus, \"passed\": true, \"measured\": \"$(grep -o 'one vs two devices[^(]*' "$out/two_gpus.log" | head -1)\"}"
  else
    echo "{\"check\": \"data_parallel\", \"gpus\": $gpus, \"passed\": false, \"log\": \"$out/two_gpus.log\"}"
  fi
else
  echo "{\"check\": \"data_parallel\", \"ran\": false, \"why\": \"fewer than two GPUs ($gpus)\"}"
fi
