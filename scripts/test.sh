#!/usr/bin/env bash
# The README's test command: lint, format check, types, then the test suite.
set -euo pipefail
cd "$(dirname "$0")/.."
ruff check .
ruff format --check .
mypy
python -m pytest "$@"
