#!/usr/bin/env bash
# Fuzz every target in turn (one at a time), SECS seconds each, with the limits of issue 19.
# Usage: bash fuzz/run_all.sh [SECS] [TARGET...]; build first (README, "Fuzzing").
# Per-target logs and a summary (executions, seconds, result) go to fuzz/work/.
set -u
cd "$(dirname "$0")"
secs=${1:-600}
shift || true
targets=${*:-plan pth exr pickle npz npy safetensors png json hub da3 mp4}
bin=target/x86_64-unknown-linux-gnu/release
mkdir -p work artifacts
for t in $targets; do
    mkdir -p "work/$t" "artifacts/$t"
    start=$(date +%s)
    ASAN_OPTIONS=detect_odr_violation=0 nice -n 15 "$bin/$t" "work/$t" "corpus/$t" \
        -rss_limit_mb=2048 -malloc_limit_mb=2048 -timeout=10 -max_total_time="$secs" \
        -print_final_stats=1 -artifact_prefix="artifacts/$t/" >"work/$t.log" 2>&1
    rc=$?
    end=$(date +%s)
    execs=$(grep -a 'stat::number_of_executed_units' "work/$t.log" | awk '{print $2}')
    echo "$t execs=${execs:-?} seconds=$((end - start)) rc=$rc" | tee -a work/summary.txt
done
