#!/usr/bin/env bash
# One device check: on a machine with a real GPU and its Vulkan driver, everything the GPU
# kernel family has to show, in one run of under 8 minutes, into one JSON.
#
#   bash benches/gpu_check.sh build            # here (needs cargo): the binaries, into .gpu_check/bin
#   bash benches/gpu_check.sh run OUT_DIR      # there (needs python3 with numpy; torch for step 5)
#
# `build` compiles tc3r-bench and the op-registry test binary in release mode and copies them
# into .gpu_check/bin (git-ignored; about 20 MB), so that a GPU machine without a Rust
# toolchain runs them: carry .gpu_check with the working tree. `run` then does, in order of
# importance, each step under its own time limit, so a slow step costs its own result only and
# the steps the budget no longer covers are skipped (and listed so):
#   1. the op registry (every op case against the CPU reference) on the device's own family and
#      precision (on a GPU: the GPU family, f16 where it has f16 shaders), which also runs the
#      GPU family forced in f32 and in f16;
#   2. the op bench at the released model's shapes (tc3r-bench --ops-only --op-sizes released)
#      beside the device's measured FMA peak;
#   3. the random released-layout weights (benches/make_released_random.py, 6.4 GB, bf16);
#   4. the released-size forward end to end (tc3r-bench --released), 12 frames at 448 x 448
#      and 480 x 832, each beside
#   5. the PyTorch reference in bf16 with its fastest attention (benches/torch_ref.py
#      --released --dtype bf16) on the same GPU; then the cold start (tc3r-bench --cold-start:
#      the first start's 300 merges and cache write, the second start from the cache);
#   6. the comparisons: the CPU family's registry, the op bench in f32 and on the CPU family,
#      the released-size forward at 448 x 448 in f32 and on the CPU family;
# and writes OUT_DIR/gpu_check.json (every step's status, seconds and results, the machine)
# with the step logs beside it. Environment: RELEASED (a folder of released-layout files to
# reuse instead of step 3), GPU_CHECK_BUDGET (seconds for the whole run, default 470),
# GPU_CHECK_SMOKE=1 (a check of the script itself on a CPU device: the ops bench's quick
# shapes, no released-size steps).
set -uo pipefail
cd "$(dirname "$0")/.."

mode=${1:-}
case "$mode" in
build)
    set -e
    mkdir -p .gpu_check/bin
    cargo build --release -p tc3r-bench
    cp target/release/tc3r-bench .gpu_check/bin/
    reg=$(cargo test --release -p tc3r-gpu --test ops_registry --no-run --message-format=json \
        | python3 -c 'import json, sys
for line in sys.stdin:
    m = json.loads(line)
    if m.get("reason") == "compiler-artifact" and m.get("executable") and m["target"]["name"] == "ops_registry":
        print(m["executable"])')
    cp "$reg" .gpu_check/bin/ops_registry
    du -sh .gpu_check/bin
    exit 0
    ;;
run) ;;
*)
    sed -n 2,29p "$0"
    exit 2
    ;;
esac

out=${2:?usage: gpu_check.sh run OUT_DIR}
mkdir -p "$out"
out=$(cd "$out" && pwd)
bin=.gpu_check/bin
for b in tc3r-bench ops_registry; do
    [ -x "$bin/$b" ] || { echo "no $bin/$b: run 'bash benches/gpu_check.sh build' first" >&2; exit 2; }
done
smoke=${GPU_CHECK_SMOKE:-0}
# A CPU device runs the kernels tens of times slower: the smoke check gets 10x the limits.
slow=1
[ "$smoke" = 1 ] && slow=10
budget=${GPU_CHECK_BUDGET:-$((470 * slow))}
start=$(date +%s)
steps="$out/steps.jsonl"
: >"$steps"

# step NAME LIMIT COMMAND...: run under min(LIMIT, what the budget has left), log to NAME.log,
# record status and seconds.
step() {
    local name=$1 limit=$(($2 * slow))
    shift 2
    local left=$((budget - ($(date +%s) - start)))
    [ "$limit" -gt "$left" ] && limit=$left
    if [ "$limit" -lt 5 ]; then
        echo "{\"step\": \"$name\", \"status\": \"skipped (budget spent)\", \"seconds\": 0}" >>"$steps"
        echo "--- $name: skipped, the budget is spent"
        return 1
    fi
    echo "--- $name (at most ${limit}s)"
    local t0=$(date +%s.%N) rc
    timeout "$limit" "$@" >"$out/$name.log" 2>&1
    rc=$?
    local secs=$(python3 -c "print(round($(date +%s.%N) - $t0, 2))")
    local status=ok
    [ $rc -eq 124 ] && status="timed out"
    [ $rc -ne 0 ] && [ $rc -ne 124 ] && status="failed (exit $rc)"
    echo "{\"step\": \"$name\", \"status\": \"$status\", \"seconds\": $secs}" >>"$steps"
    echo "    $status in ${secs}s"
    tail -n 3 "$out/$name.log" | sed 's/^/    /'
    return $rc
}

# Most important first: a step the budget no longer covers is skipped, and says so.
# 1. The registry on the device's own family and precision (the GPU family, f16 where the
#    device has f16 shaders); its binary also forces the GPU family in f32 and f16.
step registry_auto 120 "$bin/ops_registry" --test-threads 1 --nocapture

# 2. The op bench at the released shapes, the device's own family and precision.
sizes=(--op-sizes released)
[ "$smoke" = 1 ] && sizes=(--quick)
step ops_gpu 60 "$bin/tc3r-bench" --ops-only "${sizes[@]}" --kernels gpu --ops-json "$out/ops_gpu.json"

# 3. The released-layout random weights.
[ "$smoke" = 1 ] && released=none
released=${released:-${RELEASED:-}}
if [ -z "$released" ]; then
    released=/tmp/tc3r-released
    if [ ! -s "$released/model.safetensors" ]; then
        step make_released 150 python3 benches/make_released_random.py "$released"
    fi
fi
have_released=0
[ -s "$released/model.safetensors" ] && have_released=1

# e2e NAME H W BENCH-FLAGS...: the released-size forward, 12 frames.
e2e() {
    local name=$1 h=$2 w=$3
    shift 3
    mkdir -p "$out/$name"
    step "$name" 90 "$bin/tc3r-bench" --released "$released" --released-height "$h" \
        --released-width "$w" --out "$out/$name" "$@"
}
# torch NAME H W: the PyTorch bf16 reference on the same GPU.
torch_ref() {
    step "$1" 90 python3 benches/torch_ref.py --released "$released" --height "$2" --width "$3" \
        --dtype bf16 --device cuda --json
}

# 4. and 5. Released size end to end, ours (GPU family, the device's precision) and PyTorch
#    bf16, at 448 x 448, then at 480 x 832.
if [ $have_released = 1 ]; then
    e2e e2e_gpu_448x448 448 448 --kernels gpu
    torch_ref torch_bf16_448x448 448 448
    e2e e2e_gpu_480x832 480 832 --kernels gpu
    torch_ref torch_bf16_480x832 480 832
    # 5b. The cold start: the first start (300 merges on the device, the cache written) and
    #     the second (from the cache), the device's own family and precision.
    mkdir -p "$out/cold_start"
    step cold_start 120 "$bin/tc3r-bench" --cold-start "$released" --kernels gpu --out "$out/cold_start"
fi

# 6. The comparisons: the CPU family's registry, the op bench in f32 and on the CPU family,
#    the released size in f32 and on the CPU family.
TRACKCRAFT3R_KERNELS=cpu step registry_cpu 90 "$bin/ops_registry" --test-threads 1 --nocapture \
    --exact ops_registry ops_registry_split ops_registry_portable
step ops_gpu_f32 60 "$bin/tc3r-bench" --ops-only "${sizes[@]}" --kernels gpu --precision f32 \
    --ops-json "$out/ops_gpu_f32.json"
step ops_cpu 60 "$bin/tc3r-bench" --ops-only "${sizes[@]}" --kernels cpu --ops-json "$out/ops_cpu.json"
if [ $have_released = 1 ]; then
    e2e e2e_gpu_f32_448x448 448 448 --kernels gpu --precision f32
    e2e e2e_cpu_448x448 448 448 --kernels cpu
fi

# One JSON of it all.
python3 - "$out" <<'EOF'
import json, pathlib, subprocess, sys
out = pathlib.Path(sys.argv[1])
def load(p):
    try:
        return json.loads(p.read_text())
    except Exception as e:
        return {"missing": str(e)}
def last_json_line(p):
    try:
        lines = [l for l in p.read_text().splitlines() if l.startswith("{")]
        return json.loads(lines[-1]) if lines else {"missing": "no JSON line in " + p.name}
    except Exception as e:
        return {"missing": str(e)}
def registry(p):
    try:
        text = p.read_text()
    except Exception as e:
        return {"missing": str(e)}
    return {"passed": "test result: ok" in text and "FAILED" not in text,
            "summary": [l for l in text.splitlines() if l.startswith("test result:")],
            "failing_cases": [l for l in text.splitlines() if l.rstrip().endswith(("FAIL", "ERROR"))]}
def nvidia():
    try:
        return subprocess.run(["nvidia-smi", "--query-gpu=name,driver_version,memory.total",
                               "--format=csv,noheader"], capture_output=True, text=True, timeout=20).stdout.strip()
    except Exception as e:
        return f"unavailable: {e}"
report = {
    "steps": [json.loads(l) for l in (out / "steps.jsonl").read_text().splitlines() if l.strip()],
    "nvidia_smi": nvidia(),
    "registry": {"auto": registry(out / "registry_auto.log"), "cpu": registry(out / "registry_cpu.log")},
    "ops": {f: load(out / f"ops_{f}.json") for f in ("gpu", "gpu_f32", "cpu")},
    "end_to_end": {d.name: load(d / "released.json") for d in sorted(out.glob("e2e_*")) if d.is_dir()},
    "cold_start": {p.stem: load(p) for p in sorted((out / "cold_start").glob("cold_start_*.json"))},
    "torch_bf16": {p.stem: last_json_line(p) for p in sorted(out.glob("torch_bf16_*.log"))},
}
(out / "gpu_check.json").write_text(json.dumps(report, indent=1))
print(f"wrote {out / 'gpu_check.json'}")
for s in report["steps"]:
    print(f"  {s['step']:<22} {s['status']:<18} {s['seconds']:>8}s")
EOF
