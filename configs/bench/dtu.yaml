# The DTU protocol of the paper's Table 1 (2DGS's preprocessed scans, "DTU+COLMAP"): the 15 scans,
# plain 2DGS against sugar2d, all views trained (2DGS trains DTU on every image), DTU Chamfer in mm.
#   sugar2d-bench --suite configs/bench/dtu.yaml --root DTU_2DGS --dtu-root DTU_GT --output outputs/dtu
description: "DTU, 15 scans, paper protocol"
root: DTU_2DGS
scenes: [scan24, scan37, scan40, scan55, scan63, scan65, scan69, scan83, scan97, scan105, scan106, scan110, scan114, scan118, scan122]
methods: [sugar2d-2dgs, sugar2d]
dataparser_args: "--eval-mode all"
output: outputs/dtu
