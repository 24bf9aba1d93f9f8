#!/usr/bin/env bash
# Runs every cargo-fuzz target of fuzz/ for up to 1,000,000 executions or SECONDS seconds
# (default 1800, the issue's 30 minutes), with the project's limits: no input may take over 1 s
# (-timeout=1) or 2 GiB (-rss_limit_mb / -malloc_limit_mb). Two targets run at a time (this
# machine has 2 cores). Prints one markdown row per target: executions, seconds, edges covered,
# corpus size, peak RSS, and the crash/timeout/OOM files libFuzzer left (none is a pass).
#
#   cargo install cargo-fuzz            # once; needs the nightly toolchain
#   bash scripts/fuzz_all.sh [--no-build] [SECONDS] [TARGET...]
#
# The targets are built once (cargo fuzz build -O, every target) and their binaries run
# directly, so a source edit during a long run cannot trigger a rebuild mid-way;
# --no-build runs the binaries already built; --report only prints the table of the last runs.
#
# New corpus entries go to fuzz/target/corpus-work/<target> (the committed seeds under
# fuzz/corpus/<target> are only read); crashes go to fuzz/artifacts/<target>/.
set -euo pipefail
cd "$(dirname "$0")/../fuzz"
build=1
report_only=0
case "${1:-}" in
  --no-build) build=0 && shift ;;
  --report) report_only=1 && shift ;;
esac
seconds=${1:-1800}
shift || true
if ! rustup toolchain list | grep -q '^nightly'; then
  echo "no nightly toolchain: cargo fuzz needs one (rustup toolchain install nightly); skipping"
  exit 0
fi
targets=("$@")
if [ ${#targets[@]} -eq 0 ]; then
  mapfile -t targets < <(cargo +nightly fuzz list)
fi
if [ "$report_only" = 1 ]; then
  build=0
fi
if [ "$build" = 1 ]; then
  cargo +nightly fuzz build -O >/dev/null
fi
bin_dir=target/$(rustc -vV | sed -n 's/^host: //p')/release
dict_for() {
  case $1 in
    npy | npz | grab_npz | roundtrip_npy) echo "-dict=dicts/npy.dict" ;;
    ply_scene | ply_mesh | roundtrip_ply) echo "-dict=dicts/ply.dict" ;;
    mano_pickle | pt) echo "-dict=dicts/pickle.dict" ;;
    args_json | t5_config | tokenizer | init_state | manifest) echo "-dict=dicts/json.dict" ;;
    train_toml) echo "-dict=dicts/toml.dict" ;;
    obj) echo "-dict=dicts/obj.dict" ;;
    safetensors | scene_features) echo "-dict=dicts/safetensors.dict" ;;
    *) echo "" ;;
  esac
}
run_one() {
  local t=$1 log=target/fuzz-logs/$1.log
  mkdir -p target/fuzz-logs "target/corpus-work/$t" "artifacts/$t"
  # shellcheck disable=SC2046
  ASAN_OPTIONS=${ASAN_OPTIONS:-detect_odr_violation=0} \
    "$bin_dir/$t" "target/corpus-work/$t" "corpus/$t" \
    -runs=1000000 -max_total_time="$seconds" -timeout=1 -rss_limit_mb=2048 \
    -malloc_limit_mb=2048 -print_final_stats=1 -artifact_prefix="artifacts/$t/" \
    $(dict_for "$t") >"$log" 2>&1 || true
}
running=0
for t in "${targets[@]}"; do
  [ "$report_only" = 1 ] && break
  run_one "$t" &
  running=$((running + 1))
  if [ "$running" -ge 2 ]; then
    wait -n
    running=$((running - 1))
  fi
done
wait
echo "| target | executions | seconds | edges (cov) | corpus | peak RSS MB | crashes, timeouts, OOMs |"
echo "|---|---:|---:|---:|---:|---:|---|"
for t in "${targets[@]}"; do
  log=target/fuzz-logs/$t.log
  execs=$(grep -o 'stat::number_of_executed_units: [0-9]*' "$log" | grep -o '[0-9]*$' || echo "?")
  secs=$(grep -o 'Done [0-9]* runs in [0-9]* second' "$log" | grep -o 'in [0-9]*' | grep -o '[0-9]*' || echo "?")
  cov=$(grep -o 'cov: [0-9]*' "$log" | tail -1 | grep -o '[0-9]*' || echo "?")
  corp=$(grep -o 'corp: [0-9]*' "$log" | tail -1 | grep -o '[0-9]*' || echo "?")
  rss=$(grep -o 'stat::peak_rss_mb:[[:space:]]*[0-9]*' "$log" | grep -o '[0-9]*$' || echo "?")
  found=$(find "artifacts/$t" -type f 2>/dev/null | wc -l)
  echo "| $t | $execs | $secs | $cov | $corp | $rss | $found |"
done
