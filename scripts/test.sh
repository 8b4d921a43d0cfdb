#!/usr/bin/env bash
# The project's test command: install with test extras, the lint gate (scripts/lint.sh),
# then the Rust core's tests (unit + proptest properties) and the Python suite, in the
# checkout's environment (scripts/_python.sh: .venv/ unless THOR_PYTHON or a venv is active).
# "No tests collected" is a failure.  The total wall time is printed at the end, pass or fail.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/_python.sh
trap 'echo "test.sh: total wall time $((SECONDS / 60)) min $((SECONDS % 60)) s" >&2' EXIT

bash scripts/install.sh test,rerun  # the Rerun writer's tests need rerun-sdk, which [all] leaves out
bash scripts/lint.sh
cargo test --quiet
status=0
"$py" -m pytest "$@" || status=$?
if [ "$status" -eq 5 ]; then
    echo "test.sh: pytest collected no tests -- treating that as a failure" >&2
    exit 1
fi
exit "$status"
