#!/usr/bin/env bash
# The main job on the bundled default scene (called by `./run.sh demo` inside the project venv).
# Without a GPU the run is the CPU budget `sugar2d-preview` (configs/methods/sugar2d-preview.yaml:
# 800 iterations at full resolution, stage 1 only, 10-13 min on 2 cores); with CUDA it is the
# paper's `sugar2d` (30k iterations, both stages). ITERATIONS=N overrides the iteration count.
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
    METHOD=sugar2d
else
    METHOD=sugar2d-preview
fi
ARGS=()
if [ -n "${ITERATIONS:-}" ]; then
    ARGS=(--max-num-iterations "$ITERATIONS")
fi
echo "[demo] training $METHOD on $SCENE ${ARGS[*]}"
ns-train "$METHOD" --data "$SCENE" --output-dir "$OUT" --vis tensorboard --timestamp demo "${ARGS[@]}"
CONFIG="$OUT/$(basename "$SCENE")/$METHOD/demo/config.yml"
echo "[demo] held-out views against the exact GT depth and normals"
sugar2d-eval views --load-config "$CONFIG" --scene "$SCENE" --json "$OUT/views.json"
echo "[demo] stage-1 mesh (written at the end of training) against the GT mesh"
sugar2d-eval mesh --gt "$SCENE/gt_mesh.ply" --pred "$(dirname "$CONFIG")/stage1_mesh.ply" --json "$OUT/mesh.json"
