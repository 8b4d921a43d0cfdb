# Sourced by the scripts that use the checkout's Python environment (install.sh, test.sh,
# lint.sh, wheel-smoke.sh, smoke-aarch64.sh): sets `repo` (the checkout) and `py` (the
# interpreter).  `py` is $THOR_PYTHON if set (an interpreter you manage yourself, e.g.
# THOR_PYTHON=python3 where python3 is not externally managed), else the active virtual
# environment's ($VIRTUAL_ENV), else the project's own environment .venv/ in the checkout,
# which install.sh makes (PEP 668: Debian 12 and Ubuntu 24.04 refuse `pip install` into
# the distribution's python3).
repo=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
if [ -n "${THOR_PYTHON:-}" ]; then
    py=$THOR_PYTHON
elif [ -n "${VIRTUAL_ENV:-}" ]; then
    py=$VIRTUAL_ENV/bin/python
else
    py=$repo/.venv/bin/python
fi

# Stop with one line when `py` is not there yet (install.sh makes it).
require_python() {
    "$py" -c '' 2>/dev/null || {
        echo "$(basename "$0"): no Python environment at $py; run: bash scripts/install.sh test" >&2
        exit 1
    }
}
