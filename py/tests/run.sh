#!/usr/bin/env bash
# The Python tests: lint the bindings, build the wheel, install it into a fresh virtual
# environment (with numpy and pytest only) and run py/tests there against the golden files;
# beside them, py/tests/test_ray.py in a second environment with Ray (the trackcraft3r[ray]
# extra) installed too.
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
ray_pid=""
cleanup() {
    if [ -n "$ray_pid" ]; then kill "$ray_pid" 2>/dev/null || true; fi
    rm -rf "$work"
}
trap cleanup EXIT
pip_q=(--quiet --disable-pip-version-check)

# Two environments: one with numpy and pytest only (the wheel must work without its optional
# extra), one with Ray besides (the trackcraft3r[ray] extra). Ray's install goes on in the
# background while the wheel builds, and its tests run beside the others: both mostly wait
# (on the package index, on Ray's processes starting), so the step takes the longer of the
# two instead of their sum.
echo "--- py: fresh virtual environments (Ray installs in the background)"
# TC3R_PY_ENV names an environment with numpy and pytest made beforehand (.ci/run makes it while
# the tests build); the wheel is installed into it here.
if [ -n "${TC3R_PY_ENV:-}" ]; then
    py="$TC3R_PY_ENV/bin/python"
    if ! "$py" -c 'import numpy, pytest' 2>"$work/py-env.log"; then
        echo "TC3R_PY_ENV=$TC3R_PY_ENV has no working numpy and pytest:" >&2
        cat "$work/py-env.log" >&2
        exit 1
    fi
else
    python3 -m venv "$work/venv"
    py="$work/venv/bin/python"
    "$py" -m pip install "${pip_q[@]}" numpy pytest
fi
# TC3R_RAY_ENV names a Ray environment made beforehand (.ci/run makes it while the tests build);
# the wheel is installed into it here.
ray_env="${TC3R_RAY_ENV:-$work/venv-ray}"
if [ "${TC3R_NO_RAY:-0}" = 1 ]; then
    export TC3R_RAY_SKIP="TC3R_NO_RAY=1 was set"
elif [ -n "${TC3R_RAY_ENV:-}" ]; then
    if ! "$ray_env/bin/python" -c 'import ray, numpy, pytest' 2>"$work/ray-install.log"; then
        echo "TC3R_RAY_ENV=$ray_env has no working ray, numpy and pytest:" >&2
        cat "$work/ray-install.log" >&2
        exit 1
    fi
    echo 0 >"$work/ray-install.rc"
    ray_install=""
else
    python3 -m venv "$ray_env"
    ("$ray_env/bin/python" -m pip install "${pip_q[@]}" numpy pytest "ray[data]>=2.40" \
        >"$work/ray-install.log" 2>&1; echo $? >"$work/ray-install.rc") &
    ray_install=$!
fi
maturin_bin="$(command -v maturin || true)"
if [ -z "$maturin_bin" ]; then
    "$py" -m pip install "${pip_q[@]}" "maturin>=1.5,<2"
    maturin_bin="$(dirname "$py")/maturin"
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
if [ -n "${TC3R_PY_ENV:-}" ]; then
    # An environment made beforehand may hold an earlier build of the wheel.
    "$py" -m pip install "${pip_q[@]}" --no-index --force-reinstall --no-deps "${wheels[0]}"
else
    "$py" -m pip install "${pip_q[@]}" --no-index "${wheels[0]}"
fi

# Run from the temp dir so that only the installed wheel can be imported.
cd "$work"
if [ -z "${TC3R_RAY_SKIP:-}" ]; then
    if [ -n "$ray_install" ]; then wait "$ray_install" || true; fi
    if [ "$(cat "$work/ray-install.rc")" != 0 ]; then
        export TC3R_RAY_SKIP="pip install 'ray[data]' failed: $(tail -n 3 "$work/ray-install.log" | tr '\n' ' ')"
        echo "$TC3R_RAY_SKIP" >&2
    else
        "$ray_env/bin/python" -m pip install "${pip_q[@]}" --no-index --force-reinstall --no-deps "${wheels[0]}"
    fi
fi
ray_py="$py"
if [ -z "${TC3R_RAY_SKIP:-}" ]; then ray_py="$ray_env/bin/python"; fi
echo "--- py: pytest test_ray.py (the trackcraft3r[ray] extra) in the background, output below when it ends"
(TC3R_GOLDEN="$repo/tests/golden" "$ray_py" -m pytest -p no:cacheprovider -q -rs --durations=5 "$repo/py/tests/test_ray.py" \
    >"$work/ray-tests.log" 2>&1 && echo 0 >"$work/ray-tests.rc" || echo $? >"$work/ray-tests.rc") &
ray_pid=$!

echo "--- py: pytest (without Ray: the wheel must work without its optional extra)"
set +e
TC3R_GOLDEN="$repo/tests/golden" "$py" -m pytest -p no:cacheprovider -q -rs --durations=10 "$repo/py/tests" \
    --ignore="$repo/py/tests/test_ray.py"
rc=$?
set -e
wait "$ray_pid" || true
ray_pid=""
echo "--- py: pytest test_ray.py (ran beside the tests above)"
cat "$work/ray-tests.log"
ray_rc="$(cat "$work/ray-tests.rc")"
# Skipped as a whole module (TC3R_RAY_SKIP), pytest exits 5 (no tests collected): as asked.
if [ -n "${TC3R_RAY_SKIP:-}" ] && [ "$ray_rc" = 5 ]; then ray_rc=0; fi
if [ "$rc" -eq 5 ]; then
    echo "pytest collected no tests" >&2
    exit 1
fi
if [ "$rc" -ne 0 ]; then exit "$rc"; fi
exit "$ray_rc"
