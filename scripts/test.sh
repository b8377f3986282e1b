#!/usr/bin/env bash
# The test command (README): formatting, lints, then every Rust test on the Vulkan device,
# the packaging check, the embedding example, rustdoc, and the Python tests. Each step prints
# its duration, and a table of all of them closes the run (also when a step fails).
#
#   bash scripts/test.sh          # every check
#   bash scripts/test.sh --build  # only the builds the checks use (.ci/run runs this first, while
#                                 # it installs packages, then the whole script, whose builds are
#                                 # then fresh)
set -euo pipefail
cd "$(dirname "$0")/.."
mode="${1:-all}"
case "$mode" in
    all | --build) ;;
    *)
        echo "usage: bash scripts/test.sh [--build]" >&2
        exit 2
        ;;
esac
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-$(mktemp -d)}"

durations=()
run_start=$SECONDS
summary() {
    local rc=$?
    if [ -n "${bg_pid:-}" ]; then kill "$bg_pid" 2>/dev/null || true; fi
    echo "--- step durations"
    for line in "${durations[@]}"; do echo "    $line"; done
    echo "    total: $((SECONDS - run_start)) s (exit $rc)"
}
trap summary EXIT

# step NAME COMMAND...: run one step, print and record how long it took.
step() {
    local name="$1"
    shift
    echo "--- $name"
    local t0=$SECONDS
    "$@"
    local dt=$((SECONDS - t0))
    durations+=("$(printf '%5d s  %s' "$dt" "$name")")
    echo "    ($name: $dt s)"
}

# bg_start NAME COMMAND...: start a step in the background, its output kept until bg_wait
# prints it; for a step that leaves the cores idle for the ones after it to use.
bg_start() {
    bg_name="$1"
    shift
    bg_log="$(mktemp)"
    echo "--- $bg_name (in the background)"
    (
        t0=$SECONDS
        "$@" && rc=0 || rc=$?
        echo "$((SECONDS - t0))" >"$bg_log.dt"
        exit "$rc"
    ) >"$bg_log" 2>&1 &
    bg_pid=$!
}
# bg_wait: wait for the background step, print its output and duration; fail with it.
bg_wait() {
    local rc=0
    wait "$bg_pid" || rc=$?
    echo "--- $bg_name (ran in the background)"
    cat "$bg_log"
    local dt
    dt="$(cat "$bg_log.dt" 2>/dev/null || echo '?')"
    durations+=("$(printf '%5s s  %s (beside the steps before it)' "$dt" "$bg_name")")
    echo "    ($bg_name: $dt s, exit $rc)"
    rm -f "$bg_log" "$bg_log.dt"
    if [ "$rc" -ne 0 ]; then exit "$rc"; fi
}

if [ "$mode" = all ]; then step "cargo fmt --check" cargo fmt --all -- --check; fi
# The lints are checked inside the build of the tests, not in a compile of their own:
# clippy-driver is the compiler of the workspace's own crates (as under `cargo clippy`, which
# stops at `cargo check`), so one compile gives the lints and the test binaries. A separate
# `cargo clippy --workspace --all-targets` compiled everything a second time: 398 s of a
# 50-minute clean-clone run. CLIPPY_ARGS is how cargo-clippy hands `-D warnings` to the driver;
# the exported variables reach every later build of this script (the binaries and examples, the
# doc tests, rustdoc's check of the workspace, the wheel), so all targets are linted, as with
# `--all-targets`, and they share one set of artifacts.
driver="$(rustup which clippy-driver 2>/dev/null || command -v clippy-driver || true)"
if [ -z "$driver" ]; then
    echo "clippy-driver not found: install clippy (rustup component add clippy)" >&2
    exit 1
fi
export RUSTC_WORKSPACE_WRAPPER="$driver"
export CLIPPY_ARGS="-D__CLIPPY_HACKERY__warnings__CLIPPY_HACKERY__"
# One build serves the tests, the examples and the wheel (py/ is a workspace member, so its
# dependencies are the ones built here). With cargo-nextest (on CI machines) every test of every
# binary runs in one pool of processes, one per core: most tests keep a core busy (the CPU
# reference) while lavapipe would use both, so the pool keeps both cores working, where
# `cargo test` runs the binaries one after another. Doc tests and the examples then build on
# the same artifacts.
nextest=0
if cargo nextest --version >/dev/null 2>&1; then nextest=1; fi
if [ "$nextest" = 1 ]; then
    step "build: every test binary (clippy -D warnings in the same build)" \
        cargo nextest run --workspace --profile ci --no-run
else
    step "build: every test binary (clippy -D warnings in the same build)" cargo test --workspace --no-run
fi
# The targets the test build leaves out (tc3r-bench's binary outside its test harness), built
# and linted.
step "build: binaries and examples (linted)" cargo build --workspace --bins --examples
if [ "$mode" = --build ]; then exit 0; fi

if [ "$nextest" = 1 ]; then
    step "cargo nextest run (every test binary)" cargo nextest run --workspace --profile ci
fi
# The PyTorch tests need no build; the steps up to the wheel are mostly one compile or link
# at a time (about 45 % of two cores idle), so they run beside them.
bg_start "pytest: the PyTorch forward (tests/golden/reference) and its users, the bench and the training" \
    python3 -m pytest -q tests/golden/reference/test_trackcraft3r_ref.py benches/test_torch_ref.py training/test_train.py
if [ "$nextest" = 1 ]; then
    step "cargo test --doc" cargo test --workspace --doc
else
    step "cargo test" cargo test --workspace
fi
step "packaging: every published crate packages on its own" bash scripts/package_check.sh
step "embedding: the host_device example" target/debug/examples/host_device
# rustdoc checks the workspace's crates again (metadata only): without clippy-driver, whose
# lints the test build has already run on them (164 s with it, 91 s without).
step "rustdoc -D warnings" env -u RUSTC_WORKSPACE_WRAPPER -u CLIPPY_ARGS RUSTDOCFLAGS="-D warnings" \
    cargo doc -q --no-deps -p trackcraft3r
step "benches/gpu_check.sh parses (it runs on GPU machines only)" bash -n benches/gpu_check.sh
bg_wait
step "Python: the wheel in a fresh virtual environment, pytest py/tests" bash py/tests/run.sh
