#!/usr/bin/env bash
# Install the Debian packages named as arguments (the test scripts pass those they
# found missing); an error when there is no apt-get to install them with.
set -euo pipefail
[ $# -eq 0 ] && exit 0
if command -v apt-get >/dev/null 2>&1; then
    echo "installing $*"
    apt-get update -qq && apt-get install -y -qq "$@"
else
    echo "error: $* missing and no apt-get to install them" >&2
    exit 1
fi
