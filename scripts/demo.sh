#!/usr/bin/env bash
# The main job on the bundled default scene (called by `./run.sh demo` inside the project venv).
set -euo pipefail
echo "[demo] sugar2d is registered in nerfstudio:"
ns-train -h | grep sugar2d
echo "[demo] missing: the bundled synthetic scene (sugar2d-synth) and stage-1 training; nothing to train yet" >&2
exit 1
