#!/usr/bin/env bash
# The README's test command: lint, format check, types (source and tests), then the test suite
# against the INSTALLED package, then the kernel tests again without numba's JIT.
# Arguments are passed to the main pytest run (paths under tests/ work as from the repo root).
set -euo pipefail
repo="$(cd "$(dirname "$0")/.." && pwd)"
cd "$repo"
ruff check .
ruff format --check .
mypy

# tests/ is a package, so pytest's default import mode puts the directory above it on sys.path:
# run from the repo, `import codec` would find the source tree whatever is installed. A copy of
# tests/ in a fresh directory has no codec beside it, so the tests import what pip installed
# (the source tree only through an editable install, which then is what is installed).
stage="$(mktemp -d)"
trap 'rm -rf "$stage"' EXIT
mkdir "$stage/tests"
tar -C "$repo/tests" --exclude=__pycache__ -cf - . | tar -C "$stage/tests" -xf -

# conftest.py finds the clips relative to itself, which is wrong for the copy; an absolute
# MOCAP_DATA (a relative one given by the caller is resolved here, before the cd) fixes that.
export MOCAP_DATA
MOCAP_DATA="$(realpath -m "${MOCAP_DATA:-$repo/../shared/data/cmu}")"
# tests/test_installed.py compares the installed distribution with this tree.
export MOCAP_SOURCE_TREE="${MOCAP_SOURCE_TREE:-$repo}"

args=()
for a in "$@"; do
  args+=("${a#"$repo"/}")  # an absolute path into the repo's tests/ means the staged copy
done

# pytest's cache (for --lf) and hypothesis' example database (failures replay first) stay in
# the repo across runs, as they would without the copy.
mkdir -p "$repo/.hypothesis"
ln -s "$repo/.hypothesis" "$stage/.hypothesis"
cd "$stage"
pytest=(
  python -m pytest -c "$repo/pyproject.toml" --rootdir "$stage" -o "cache_dir=$repo/.pytest_cache"
)
set +e
"${pytest[@]}" "${args[@]}"
rc=$?

# The kernels' pure-Python path (what numba compiles) must give the same answers: the tests
# marked `kernels` (among those selected) again with the JIT off. -m replaces addopts'
# "not slow", hence both here. It runs even when the main run failed, so one log shows both.
NUMBA_DISABLE_JIT=1 "${pytest[@]}" -q -m "kernels and not slow" "${args[@]}"
rc_nojit=$?
set -e
if [ "$rc_nojit" -eq 5 ] && [ "${#args[@]}" -gt 0 ]; then
  echo "test.sh: no kernel tests among the selected ones; no JIT-off re-run" >&2
  rc_nojit=0
fi
# The main run's status first: its 5 ("no tests collected") is what .ci/run checks for.
if [ "$rc" -ne 0 ]; then
  exit "$rc"
fi
exit "$rc_nojit"
