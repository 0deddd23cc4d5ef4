# Paper Table 2 on the bundled synthetic scenes (exact GT, masks, monocular-like priors), rendered
# on first use into ROOT. A CPU budget: 1000 stage-1 iterations, 600 of stage 2.
#   sugar2d-bench --suite configs/bench/synthetic.yaml [--root outputs/synthetic]
description: "Table 2 ablation, synthetic bunny and cow"
root: outputs/synthetic
scenes:
  - name: bunny
    synth: {priors: degraded}
  - name: cow
    synth: {mesh: cow, texture: coffee, seed: 1, priors: degraded}
methods: [sugar2d-2dgs, sugar2d-ni, sugar2d-np, sugar2d-coarse, sugar2d]
max_num_iterations: 1000
refine_iterations: 600
output: outputs/bench-synthetic
