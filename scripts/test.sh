#!/usr/bin/env bash
# The test command (README): formatting, lints, then every Rust test on the Vulkan device.
set -euo pipefail
cd "$(dirname "$0")/.."
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-$(mktemp -d)}"

echo "--- cargo fmt --check"
cargo fmt --all -- --check
echo "--- cargo clippy"
cargo clippy --workspace --all-targets -- -D warnings
echo "--- cargo test"
cargo test --workspace
echo "--- packaging: every published crate packages on its own"
bash scripts/package_check.sh
echo "--- embedding: host_device example, rustdoc -D warnings"
cargo run -q -p trackcraft3r --example host_device
RUSTDOCFLAGS="-D warnings" cargo doc -q --no-deps -p trackcraft3r
echo "--- benches/gpu_check.sh parses (it runs on GPU machines only: GPU_CHECK_SMOKE=1 runs it here)"
bash -n benches/gpu_check.sh
echo "--- pytest: the PyTorch forward (tests/golden/reference) and its users, the bench and the training"
python3 -m pytest -q tests/golden/reference/test_trackcraft3r_ref.py benches/test_torch_ref.py training/test_train.py
echo "--- Python: the wheel in a fresh virtual environment, pytest py/tests"
bash py/tests/run.sh
