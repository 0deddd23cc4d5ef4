#!/usr/bin/env bash
# sugar2d set-up and entry point: `./run.sh demo` (main job on the bundled scene) or `./run.sh test`.
# Both set everything up first (system packages, .venv, the project) and skip what is already done.
set -euo pipefail
cd "$(dirname "$0")"
ROOT=$(pwd)
VENV="$ROOT/.venv"
PY=${PYTHON:-python3.11}

need_apt=()
# open3d 0.20 links libusb-1.0 at import time
dpkg -s libusb-1.0-0 >/dev/null 2>&1 || need_apt+=(libusb-1.0-0)
if [ ${#need_apt[@]} -gt 0 ]; then
    echo "[setup] installing system packages: ${need_apt[*]}"
    SUDO=""
    [ "$(id -u)" -eq 0 ] || SUDO="sudo"
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${need_apt[@]}" >/dev/null
fi

if [ ! -x "$VENV/bin/python" ]; then
    echo "[setup] creating $VENV"
    "$PY" -m venv "$VENV"
fi
stamp="$VENV/.sugar2d-installed"
want=$(sha256sum pyproject.toml | cut -d' ' -f1)
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
    echo "[setup] installing sugar2d and its dependencies into $VENV (a few minutes the first time)"
    "$VENV/bin/python" -m pip install -q --upgrade pip
    "$VENV/bin/python" -m pip install -q -e ".[test]"
    echo "$want" > "$stamp"
fi
export PATH="$VENV/bin:$PATH"

case "${1:-}" in
    test)
        shift
        # compile rasterizer_cuda's extensions first: a kernel that does not build fails the run
        # (the CUDA one needs nvcc, not a GPU; without nvcc only the host build is checked)
        if command -v nvcc >/dev/null 2>&1 || [ -n "${CUDA_HOME:-}" ]; then
            python -m rasterizer_cuda.build
        else
            echo "[test] nvcc not found: building only the host extension of rasterizer_cuda" >&2
            python -m rasterizer_cuda.build --host
        fi
        set +e
        python -m pytest -q "$@"
        rc=$?
        set -e
        if [ $rc -eq 5 ]; then
            echo "pytest collected no tests: failing" >&2
            exit 1
        fi
        exit $rc
        ;;
    demo)
        shift
        exec bash "$ROOT/scripts/demo.sh" "$@"
        ;;
    *)
        echo "usage: ./run.sh demo | test [pytest args]" >&2
        exit 2
        ;;
esac
