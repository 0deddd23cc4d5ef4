"""Let nerfstudio 1.1.5 load its own checkpoints under torch >= 2.6.

torch.load defaults to weights_only=True since 2.6, and nerfstudio's exponential-decay scheduler
stores learning rates as numpy float64 in the optimizer state, so `ns-eval`, `ns-render` and resuming
fail with "Unsupported global: numpy.core.multiarray.scalar". Allow-listing exactly the numpy scalar
reconstructor and float dtypes (not arbitrary pickles) makes those checkpoints load again.
"""

from __future__ import annotations

import numpy as np
import torch


def allow_numpy_scalars() -> None:
    torch.serialization.add_safe_globals([np.core.multiarray.scalar, np.dtype, np.dtypes.Float64DType,
                                          np.dtypes.Float32DType, np.dtypes.Int64DType])
