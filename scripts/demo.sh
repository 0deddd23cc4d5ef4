#!/usr/bin/env bash
# The main job on the bundled default scene (called by `./run.sh demo` inside the project venv).
set -euo pipefail
SCENE=${SCENE:-demo/bunny}
if [ ! -f "$SCENE/transforms.json" ]; then
    echo "[demo] rendering the bundled synthetic bunny scene into $SCENE"
    sugar2d-synth "$SCENE"
fi
echo "[demo] oracle: exact GT depth fused with the method's TSDF settings (the best a fused mesh can do)"
sugar2d-eval oracle "$SCENE" --json "$SCENE/oracle.json"
echo "[demo] training sugar2d on $SCENE"
ns-train sugar2d --data "$SCENE" --output-dir demo/outputs --vis tensorboard
