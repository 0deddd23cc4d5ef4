"""Stage-1 model of sugar2d: 2DGS surfels with Metric3D priors (paper §2.1).

The configuration carries the paper's knobs; the model itself arrives with the stage-1 issue and
until then stops with a one-line "not implemented yet" message.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Type

from nerfstudio.models.base_model import Model, ModelConfig

from sugar2d_method.errors import NotImplementedYet


@dataclass
class Sugar2DModelConfig(ModelConfig):
    """Stage-1 (2DGS + priors) model configuration, paper defaults."""

    _target: Type = field(default_factory=lambda: Sugar2DModel)
    lambda_dssim: float = 0.2  # Lp = (1 - λ) L1 + λ D-SSIM (2DGS/3DGS)
    lambda_depth_normal: float = 0.05  # λc, depth-normal consistency Lc (2DGS), from 7k of 30k
    lambda_normal_prior: float = 0.1  # λn, normal prior Ln = 1 - N·Ñ (paper §2.1)
    lambda_distortion: float = 1000.0  # λd, distortion Ld (2DGS DTU setting), from 3k of 30k
    init_pixels_per_image: int = 1000  # depth-prior samples per image for initialisation (paper §2.1)
    init_max_points: int = 75000  # cap on the initial surfel count (paper §2.1)
    dbscan_iteration: int = 7000  # DBSCAN pruning step at 30k total (supplementary §2)
    dbscan_k: int = 4  # k-NN and DBSCAN min_samples (supplementary §2)
    dbscan_eps_percentile: float = 90.0  # eps = this percentile of k-NN distances (supplementary §2)
    near_plane: float = 0.01  # surfel/intersection near cull in nerfstudio's normalised frame
    far_plane: float = 100.0  # far cull; also normalises the distortion depth


class Sugar2DModel(Model):
    """Placeholder that refuses to train until the stage-1 model is built."""

    config: Sugar2DModelConfig

    def populate_modules(self) -> None:
        raise NotImplementedYet("sugar2d stage-1 model (surfel training with priors); the rasterizer exists in rasterizer_cuda")
