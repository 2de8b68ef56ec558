#!/usr/bin/env bash
# The tests that drive pixelstage through tools from outside the project
# (issue 16; docs/operations.md): `pixelstage top` under tmux, the run report
# in headless Chromium, and the Python example (examples/python/live.py) in a
# virtual environment with the iceoryx2 and numpy packages from PyPI.
# Installs what they need from Debian's packages where it is missing.
set -euo pipefail
cd "$(dirname "$0")/.."
need=()
command -v tmux >/dev/null 2>&1 || need+=(tmux)
command -v chromium >/dev/null 2>&1 || need+=(chromium)
python3 -c 'import venv, ensurepip' >/dev/null 2>&1 || need+=(python3-venv)
bash deploy/install-missing.sh "${need[@]}"
venv=target/pyvenv
if [ ! -x "$venv/bin/python" ]; then
    python3 -m venv "$venv"
fi
"$venv/bin/pip" install -q --disable-pip-version-check -r examples/python/requirements.txt
export PIXELSTAGE_PYTHON="$PWD/$venv/bin/python"
cargo test --release -p pixelstage-tests --features tools --test python --test top --test report_html
