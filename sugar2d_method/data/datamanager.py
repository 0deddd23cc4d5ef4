"""The sugar2d datamanager: nerfstudio's full-image datamanager, safe on a CPU-only machine.

nerfstudio 1.1.5 switches image caching to "cpu" above 500 training images, and "cpu" caching
calls `pin_memory()`, which fails without a CUDA driver. On a CPU device this datamanager caches
on the device itself (the "gpu" path, which just moves tensors to `self.device`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Dict, List, Literal, Type

import torch
from nerfstudio.data.datamanagers.full_images_datamanager import FullImageDatamanager, FullImageDatamanagerConfig


@dataclass
class Sugar2DDataManagerConfig(FullImageDatamanagerConfig):
    """Full-image datamanager for sugar2d."""

    _target: Type = field(default_factory=lambda: Sugar2DDataManager)


class Sugar2DDataManager(FullImageDatamanager):
    """Full images and cameras, cached where pinning memory is possible."""

    config: Sugar2DDataManagerConfig

    def _load_images(
        self, split: Literal["train", "eval"], cache_images_device: Literal["cpu", "gpu"]
    ) -> List[Dict[str, torch.Tensor]]:
        if cache_images_device == "cpu" and not torch.cuda.is_available():
            cache_images_device = "gpu"  # "gpu" = the datamanager's device, here the CPU: no pin_memory()
        return super()._load_images(split, cache_images_device)
