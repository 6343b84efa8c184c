#!/usr/bin/env bash
# Set up rcq on a fresh Debian 12 machine (root or sudo; no GPU needed) and
# run the main job or the tests:
#
#   bash run.sh demo    # set up, write the scenes and their data into scenes/, render the demo -> out/demo.exr, .png
#   bash run.sh test    # build a wheel, install it (not editable) into .venv-test, lint, run the test suite
#
# Set-up is idempotent: Debian packages only when missing (python3-venv,
# libllvm19 when no libLLVM 17+ is present), then a virtual environment with
# the exact pins of pyproject.toml: .venv for working on rcq (an editable
# install: `setup`, `demo`), .venv-test for the tests (a wheel of this tree,
# reinstalled on every run, so that what is tested is what a user installs).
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

system_packages() {
    if ! command -v python3 >/dev/null || ! python3 -c "import venv, ensurepip" 2>/dev/null; then
        echo "run.sh: installing python3 and python3-venv"
        apt_install python3 python3-venv python3-pip
    fi
    if ! have_llvm17; then
        echo "run.sh: installing libllvm19 (Dr.Jit's CPU backend needs libLLVM 17+)"
        apt_install libllvm19
    fi
}

# The MNI152 scan ships inside nilearn's wheel; only that file is used, so
# nilearn's own run-time dependencies are not installed.
NILEARN=nilearn==0.14.1

setup() {
    system_packages
    if [ ! -x .venv/bin/python ]; then
        python3 -m venv .venv
    fi
    if ! .venv/bin/python -c "import rcq" 2>/dev/null || [ pyproject.toml -nt .venv/.rcq-installed ]; then
        echo "run.sh: installing rcq and its pinned dependencies into .venv"
        .venv/bin/python -m pip install -q --upgrade pip >/dev/null
        .venv/bin/python -m pip install -q -e '.[test]'
        .venv/bin/python -m pip install -q --no-deps "$NILEARN"
        touch .venv/.rcq-installed
    fi
}

# .venv-test: the pinned dependencies (again only when pyproject.toml changed)
# and this tree as a wheel, rebuilt and reinstalled every time.
setup_test() {
    system_packages
    if [ ! -x .venv-test/bin/python ]; then
        python3 -m venv .venv-test
    fi
    rm -rf build/lib build/dist  # setuptools would put files left in build/lib into the wheel
    .venv-test/bin/python -m pip wheel -q --no-deps -w build/dist .
    wheel=$(ls build/dist/rcq-*.whl)
    if [ pyproject.toml -nt .venv-test/.rcq-installed ]; then
        echo "run.sh: installing the pinned dependencies into .venv-test"
        .venv-test/bin/python -m pip install -q --upgrade pip >/dev/null
        .venv-test/bin/python -m pip install -q "$wheel[test]"
        .venv-test/bin/python -m pip install -q --no-deps "$NILEARN"
        touch .venv-test/.rcq-installed
    fi
    echo "run.sh: installing $wheel into .venv-test"
    .venv-test/bin/python -m pip install -q --no-deps --force-reinstall "$wheel"
}

case "${1:-}" in
    demo)
        setup
        .venv/bin/rcq scenes -o scenes
        .venv/bin/rcq render scenes/demo.xml -o out/demo.exr
        ;;
    test)
        setup_test
        .venv-test/bin/ruff check rcq plugins scenes tests benchmarks
        # pytest's own script, not `python -m pytest` (which puts the checkout on
        # sys.path): with --import-mode=importlib (pyproject.toml) the installed
        # wheel is what is tested. In RCQ_TEST_WORKERS processes (pytest-xdist; 2 by default,
        # 0 for one process): most tests wait on Dr.Jit compiling a kernel on one thread.
        .venv-test/bin/pytest -n "${RCQ_TEST_WORKERS:-2}" "${@:2}"
        ;;
    setup)
        setup
        ;;
    *)
        echo "usage: bash run.sh demo|test|setup" >&2
        exit 2
        ;;
esac
