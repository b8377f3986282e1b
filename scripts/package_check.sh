#!/usr/bin/env bash
# Packaging check: every published crate packages on its own (its files, the demo assets it
# embeds, its metadata). The fast form (the default, run by scripts/test.sh) lists and
# packages each crate without building it; `--verify` runs `cargo publish --workspace
# --dry-run` (cargo >= 1.90), which also builds every packaged crate against the others in
# dependency order (slow: a full release-like build of the workspace).
# Publish order (each after what it depends on): tc3r-dtype, tc3r-pickle, tc3r-io,
# tc3r-shaders, tc3r-gpu, tc3r-weights, tc3r-hub, tc3r-model, tc3r-track, trackcraft3r,
# trackcraft3r-cli.
# The crates that are not published (publish = false) are left out: cargo would package them
# too and fail on their path-only dependencies: the development-only ones, and the Python
# extension (py/, shipped as a wheel built by maturin, not as a crate).
set -euo pipefail
cd "$(dirname "$0")/.."

dev_only=(--exclude tc3r-bench --exclude tc3r-fuzz --exclude tc3r-testkit --exclude trackcraft3r-py)
if [ "${1:-}" = "--verify" ]; then
    cargo publish --workspace "${dev_only[@]}" --dry-run --allow-dirty
else
    cargo package --workspace "${dev_only[@]}" --no-verify --allow-dirty
fi
