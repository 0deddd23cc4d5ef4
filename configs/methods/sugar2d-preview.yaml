# A CPU budget (what ./run.sh demo trains without a GPU): stage 1 for 800 of the paper's 30k
# iterations (every schedule step scaled with it), its TSDF mesh, no refinement. 10-13 minutes at
# 320x240 on 2 cores (benchmarks/RESULTS.md, CPU timings).
name: sugar2d-preview
description: "sugar2d stage 1 at a CPU budget: 800 iterations (schedule scaled), TSDF mesh, no refinement."
base: sugar2d
overrides:
  max_num_iterations: 800
  steps_per_eval_all_images: 800
  stop_after_stage1: true
