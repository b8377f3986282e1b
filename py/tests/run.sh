#!/usr/bin/env bash
# The Python tests: lint the bindings, build the wheel, install it into a fresh virtual
# environment (with numpy and pytest only) and run py/tests there against the golden files;
# then install Ray (the trackcraft3r[ray] extra) into it and run py/tests/test_ray.py.
#
#   bash py/tests/run.sh            # debug wheel (the test profile: fast to build)
#   TC3R_PY_RELEASE=1 bash py/tests/run.sh
#
# Needs python3 with the venv module; maturin is taken from PATH, else installed into the venv.
set -euo pipefail
cd "$(dirname "$0")/../.."
repo="$(pwd)"
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-$(mktemp -d)}"
# Build into the workspace's target folder (py/ is a workspace member, formatted and linted with
# the rest by scripts/test.sh): the dependencies the wheel shares with the workspace (wgpu,
# naga, ...) are then compiled once, not twice.
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$repo/target}"

work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT

echo "--- py: fresh virtual environment"
python3 -m venv "$work/venv"
py="$work/venv/bin/python"
"$py" -m pip install --quiet --disable-pip-version-check numpy pytest
maturin_bin="$(command -v maturin || true)"
if [ -z "$maturin_bin" ]; then
    "$py" -m pip install --quiet --disable-pip-version-check "maturin>=1.5,<2"
    maturin_bin="$work/venv/bin/maturin"
fi

echo "--- py: maturin build"
profile=()
if [ "${TC3R_PY_RELEASE:-0}" = 1 ]; then profile=(--release); fi
"$maturin_bin" build "${profile[@]}" -m py/Cargo.toml -i "$py" -o "$work/wheels"
wheels=("$work"/wheels/trackcraft3r-*.whl)
if [ "${#wheels[@]}" -ne 1 ] || [ ! -f "${wheels[0]}" ]; then
    echo "expected exactly one wheel, found: ${wheels[*]}" >&2
    exit 1
fi
case "${wheels[0]}" in
    *-cp39-abi3-*) ;;
    *) echo "not an abi3 (cp39) wheel: ${wheels[0]}" >&2; exit 1 ;;
esac
"$py" -m pip install --quiet --disable-pip-version-check --no-index "${wheels[0]}"

echo "--- py: pytest (without Ray: the wheel must work without its optional extra)"
# Run from the temp dir so that only the installed wheel can be imported.
cd "$work"
set +e
TC3R_GOLDEN="$repo/tests/golden" "$py" -m pytest -p no:cacheprovider -q -rs "$repo/py/tests" \
    --ignore="$repo/py/tests/test_ray.py"
rc=$?
set -e
if [ "$rc" -eq 5 ]; then
    echo "pytest collected no tests" >&2
    exit 1
fi
if [ "$rc" -ne 0 ]; then exit "$rc"; fi

echo "--- py: Ray (the trackcraft3r[ray] extra) in the same environment, pytest test_ray.py"
if [ "${TC3R_NO_RAY:-0}" = 1 ]; then
    export TC3R_RAY_SKIP="TC3R_NO_RAY=1 was set"
elif ! "$py" -m pip install --quiet --disable-pip-version-check "ray[data]>=2.40" >"$work/ray-install.log" 2>&1; then
    export TC3R_RAY_SKIP="pip install 'ray[data]' failed: $(tail -n 3 "$work/ray-install.log" | tr '\n' ' ')"
    echo "$TC3R_RAY_SKIP" >&2
fi
TC3R_GOLDEN="$repo/tests/golden" "$py" -m pytest -p no:cacheprovider -q -rs "$repo/py/tests/test_ray.py"
