"""Camera-axis conventions: nerfstudio's transforms.json stores OpenGL camera-to-world matrices
(x right, y up, z back); everything in sugar2d computes in OpenCV axes (x right, y down, z forward)."""

from __future__ import annotations

import numpy as np

# c2w_gl = c2w_cv @ FLIP_YZ and c2w_cv = c2w_gl @ FLIP_YZ (the flip is its own inverse)
FLIP_YZ = np.diag([1.0, -1.0, -1.0, 1.0])
