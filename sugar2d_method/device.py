"""Device defaults: CUDA where a GPU is visible, else the CPU (no flag needed on a CPU machine)."""

from __future__ import annotations

from typing import Literal

import torch


def default_device_type() -> Literal["cpu", "cuda"]:
    """nerfstudio's `machine.device_type` for this machine."""
    return "cuda" if torch.cuda.is_available() else "cpu"
