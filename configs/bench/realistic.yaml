# Scenes like photos (sugar2d-synth --renderer pathtrace: ground, sky, sun, sensor noise, no masks
# used, realistic priors), rendered on first use into ROOT (needs the realistic extra). Evaluated on
# the object crop (sugar2d-eval mesh --scene). A CPU budget: 1000 stage-1 iterations at 256x192.
#   sugar2d-bench --suite configs/bench/realistic.yaml [--root outputs/real]
description: "Realistic path-traced scenes: Table 2 stage-1 rows and the preset for unmasked photos"
root: outputs/real
scenes:
  - name: bunny
    synth: {renderer: pathtrace, width: 256, height: 192, priors: realistic}
  - name: cow
    synth: {renderer: pathtrace, mesh: cow, texture: coffee, seed: 1, width: 256, height: 192, priors: realistic}
methods: [sugar2d-2dgs, sugar2d-ni, sugar2d-np, sugar2d-coarse, sugar2d-unmasked]
max_num_iterations: 1000
output: outputs/bench-realistic
