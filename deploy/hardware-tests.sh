#!/usr/bin/env bash
# The hardware boundaries' tests (issue 15, docs/deploy.md): pixelstage built with
# `--features hardware` (a Video4Linux2 camera, the LCD as a full-screen window),
# the LCD window checked pixel for pixel under Xvfb, the camera's errors.
# Installs what they need from Debian's packages where it is missing: libclang
# (the V4L2 bindings are generated at build time) and Xvfb.
set -euo pipefail
cd "$(dirname "$0")/.."
need=()
# libclang itself (libclang.so or libclang-N.so), which bindgen loads; not
# libclang-cpp, which a machine may have without it.
if ! compgen -G "/usr/lib/llvm-*/lib/libclang.so*" >/dev/null \
    && ! compgen -G "/usr/lib/llvm-*/lib/libclang-[0-9]*.so*" >/dev/null \
    && ! compgen -G "/usr/lib/*/libclang-[0-9]*.so*" >/dev/null \
    && ! compgen -G "/usr/lib/*/libclang.so*" >/dev/null; then
    need+=(libclang-dev)
fi
command -v Xvfb >/dev/null 2>&1 || need+=(xvfb)
bash deploy/install-missing.sh "${need[@]}"
cargo test --release -p pixelstage-vision --features v4l2,window --lib -- lcd source
cargo test --release -p pixelstage-tests --features hardware --test hardware
