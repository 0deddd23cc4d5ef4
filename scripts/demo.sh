#!/usr/bin/env bash
# The main job on the bundled default scene (called by `./run.sh demo` inside the project venv).
# Without a GPU the run is CPU-sized (ITERATIONS, default 800, at full resolution, 10-13 min on
# 2 cores); with CUDA it is the paper's 30k iterations.
set -euo pipefail
SCENE=${SCENE:-demo/bunny}
OUT=${OUT:-demo/outputs}
if [ ! -d "$SCENE/priors" ]; then
    echo "[demo] rendering the bundled synthetic bunny scene (with monocular-like priors) into $SCENE"
    rm -rf "$SCENE"
    sugar2d-synth "$SCENE" --priors degraded
fi
echo "[demo] oracle: exact GT depth fused with the method's TSDF settings (the best a fused mesh can do)"
sugar2d-eval oracle "$SCENE" --json "$SCENE/oracle.json"
if python -c "import torch, sys; sys.exit(0 if torch.cuda.is_available() else 1)"; then
    ARGS=(--max-num-iterations "${ITERATIONS:-30000}")
else
    ARGS=(--max-num-iterations "${ITERATIONS:-800}" --stop-after-stage1 True)
fi
echo "[demo] training sugar2d stage 1 on $SCENE (${ARGS[*]})"
ns-train sugar2d --data "$SCENE" --output-dir "$OUT" --vis tensorboard --timestamp demo "${ARGS[@]}"
CONFIG="$OUT/$(basename "$SCENE")/sugar2d/demo/config.yml"
echo "[demo] held-out views against the exact GT depth and normals"
sugar2d-eval views --load-config "$CONFIG" --scene "$SCENE" --json "$OUT/views.json"
echo "[demo] stage-1 mesh (written at the end of training) against the GT mesh"
sugar2d-eval mesh --gt "$SCENE/gt_mesh.ply" --pred "$(dirname "$CONFIG")/stage1_mesh.ply" --json "$OUT/mesh.json"
