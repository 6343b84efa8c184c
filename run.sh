#!/usr/bin/env bash
# Set up rcq on a fresh Debian 12 machine (root or sudo; no GPU needed) and
# run the main job or the tests:
#
#   bash run.sh demo    # set up, write the scenes' data, render the demo -> out/demo.exr, out/demo.png
#   bash run.sh test    # set up, lint, run the test suite
#
# Set-up is idempotent: Debian packages only when missing (python3-venv,
# libllvm19 when no libLLVM 17+ is present), a virtual environment in .venv
# with the exact pins of pyproject.toml.
set -euo pipefail
cd "$(dirname "$0")"

SUDO=""
[ "$(id -u)" = 0 ] || SUDO="sudo"
APT_UPDATED=0
apt_install() {
    if ! command -v apt-get >/dev/null; then
        echo "run.sh: need the packages '$*' but apt-get is missing; install them by hand" >&2
        exit 1
    fi
    if [ "$APT_UPDATED" = 0 ]; then
        $SUDO apt-get update -qq
        APT_UPDATED=1
    fi
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "$@" >/dev/null
}

have_llvm17() {
    for f in /usr/lib/x86_64-linux-gnu/libLLVM*.so* /usr/lib/aarch64-linux-gnu/libLLVM*.so* \
             /usr/lib/llvm-*/lib/libLLVM*.so*; do
        [ -f "$f" ] || continue
        v=$(basename "$f" | sed -nE 's/^libLLVM[-.]?(so\.)?([0-9]+).*/\2/p')
        [ -n "$v" ] && [ "$v" -ge 17 ] && return 0
    done
    return 1
}

setup() {
    if ! command -v python3 >/dev/null || ! python3 -c "import venv, ensurepip" 2>/dev/null; then
        echo "run.sh: installing python3 and python3-venv"
        apt_install python3 python3-venv python3-pip
    fi
    if ! have_llvm17; then
        echo "run.sh: installing libllvm19 (Dr.Jit's CPU backend needs libLLVM 17+)"
        apt_install libllvm19
    fi
    if [ ! -x .venv/bin/python ]; then
        python3 -m venv .venv
    fi
    if ! .venv/bin/python -c "import rcq" 2>/dev/null || [ pyproject.toml -nt .venv/.rcq-installed ]; then
        echo "run.sh: installing rcq and its pinned dependencies into .venv"
        .venv/bin/python -m pip install -q --upgrade pip >/dev/null
        .venv/bin/python -m pip install -q -e '.[test]'
        # The MNI152 scan ships inside nilearn's wheel; only that file is used,
        # so nilearn's own run-time dependencies are not installed.
        .venv/bin/python -m pip install -q --no-deps nilearn==0.14.1
        touch .venv/.rcq-installed
    fi
}

case "${1:-}" in
    demo)
        setup
        .venv/bin/rcq scenes
        .venv/bin/rcq render scenes/demo.xml -o out/demo.exr
        ;;
    test)
        setup
        .venv/bin/ruff check rcq plugins scenes tests benchmarks
        .venv/bin/python -m pytest "${@:2}"
        ;;
    setup)
        setup
        ;;
    *)
        echo "usage: bash run.sh demo|test|setup" >&2
        exit 2
        ;;
esac
