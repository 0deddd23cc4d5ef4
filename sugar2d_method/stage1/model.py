"""Stage-1 model of sugar2d: 2DGS surfels with monocular depth/normal priors (paper §2.1).

Surfels (2 scales, SH colours) are rendered by `rasterizer_cuda.rasterize_surfels`; the loss is
L = Lp + λc Lc + λn Ln + λd Ld (`losses.py`); 2DGS density control (`density.py`) and the DBSCAN
prune (`pruning.py`) run as training callbacks; the prior-guided initialisation is `init.py`.
All step numbers follow `schedule.py` (the paper's 30k, scaled to the run's length).

Resume: nerfstudio 1.1.5 builds the optimizers before it loads a checkpoint. `load_state_dict`
therefore resizes the existing parameters in place (`param.data = ...`) instead of replacing them,
so the optimizers keep pointing at the live tensors and then load their own state on top.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Dict, List, Literal, Optional, Tuple, Type

import numpy as np
import torch
from nerfstudio.cameras.cameras import Cameras
from nerfstudio.engine.callbacks import TrainingCallback, TrainingCallbackAttributes, TrainingCallbackLocation
from nerfstudio.engine.schedulers import ExponentialDecaySchedulerConfig
from nerfstudio.models.base_model import Model, ModelConfig
from nerfstudio.utils import colormaps
from nerfstudio.utils.rich_utils import CONSOLE
from torch import Tensor, nn

from rasterizer_cuda import normal_from_depth, rasterize_surfels
from sugar2d_method.frames import FLIP_YZ
from sugar2d_method.mesh.border import check_border
from sugar2d_method.mesh.extract import MeshExtractionConfig, mesh_from_pipeline
from sugar2d_method.mesh.io import mesh_to_original_frame, write_mesh

from .curvature import curvature_weights, normal_curvature
from .facet_split import facet_candidates, view_sagitta
from .density import (DensityConfig, DensityStats, densify_and_prune, keep_surfels, pixel_weights, reset_opacity,
                      scene_extent)
from .init import PH_MIN_NCC, InitPoints, knn_scales, prior_init, quats_from_normals
from .multiview import TrainingViews, multiview_ncc_loss
from .losses import depth_edge_weight, depth_normal_loss, distortion_loss, normal_prior_loss, opacity_entropy, photometric_loss, psnr, ssim
from .background import loss_target, step_background, training_target, uses_random_background
from .sky import SkyBackground, ray_directions, sky_alpha_loss, sky_labels
from .pruning import clone_merge_voxel, dbscan_applies, dbscan_keep_mask
from .schedule import PAPER_ITERATIONS, PaperSchedule, RunSchedule, densify_window, scaled_schedule

PARAM_NAMES = ("means", "scales", "quats", "features_dc", "features_rest", "opacities")
SH_C0 = 0.28209479177387814


@dataclass
class Sugar2DModelConfig(ModelConfig):
    """Stage-1 (2DGS + priors) model configuration, paper defaults."""

    _target: Type = field(default_factory=lambda: Sugar2DModel)
    lambda_dssim: float = 0.2  # Lp = (1 - λ) L1 + λ D-SSIM (2DGS/3DGS)
    lambda_depth_normal: float = 0.05  # λc, depth-normal consistency Lc (2DGS), from 7k of 30k
    depth_normal_edge_cos: float = 0.0  # not in the paper: Lc left out where the depth normal is within this |cos| of the view ray (a depth jump, losses.depth_edge_weight); 0 = everywhere (2DGS)
    lambda_normal_prior: float = 0.1  # λn, normal prior Ln = 1 - N·Ñ (paper §2.1); 0 = plain 2DGS
    normal_prior_confidence: bool = False  # weight Ln per pixel by the prior's normal confidence κ (not in the paper)
    lambda_distortion: float = 1000.0  # λd, distortion Ld (2DGS DTU setting), from 3k of 30k
    lambda_multiview: float = 0.0  # not in 2D-SuGaR: PGSR's multi-view photometric consistency L_mvrgb (0.15 there), 1 - NCC of the rendered surface's patches in the nearest views, from λc's start (stage1/multiview.py); 0 = off
    multiview_pixels: int = 4096  # pixels per step of the multi-view term (PGSR: every pixel)
    multiview_surface: Literal["depth", "plane"] = "depth"  # the multi-view term's patch: at each patch pixel's rendered depth, or on the pixel's rendered depth/normal plane (PGSR's homography; behind a curved surface, stage1/multiview.py)
    depth_ratio: float = 1.0  # 2DGS surface depth = (1-r) expected + r median (DTU/TnT use 1)
    init_depth_samples: bool = True  # paper §2.1: add prior-depth samples to the SfM points
    init_normals: bool = True  # paper §2.1: orient prior-depth samples by the prior normal
    init_depth_correction: Literal["none", "sfm-local", "multiview", "photometric"] = "none"  # not in the paper: correct each depth sample by its SfM neighbours in that view, the other views' prior depths, or the photos (plane sweep; stage1/init.py)
    init_drop_unconfirmed: bool = False  # not in the paper: init_depth_correction photometric drops the textured samples the photos reject instead of keeping their prior depth (stage1/init.py)
    init_sweep_min_ncc: float = PH_MIN_NCC  # not in the paper: init_depth_correction photometric moves a sample only where the mean NCC of its best neighbours reaches this (stage1/init.py)
    init_sweep_fill: Literal["prior", "neighbours"] = "prior"  # not in the paper: init_depth_correction photometric's unmoved samples keep the prior depth, or take the correction of the moved samples beside them (stage1/init.py)
    init_sweep_surface: Literal["plane", "chord", "auto"] = "plane"  # not in the paper: init_depth_correction photometric's patch on the prior-normal plane, following the prior normals' curvature (chords), or chords only where the prior normals curve (auto; stage1/init.py)
    init_sample_weighting: Literal["centre", "curvature"] = "centre"  # paper §2.1: centre-weighted depth samples; "curvature" (not in the paper) also weights them by the prior normals' curvature (stage1/init.py)
    init_skip_depth_edges: bool = False  # not in the paper: no depth samples within 3 px of a >10% jump of the prior depth (blurred occlusion edges; stage1/init.py)
    init_pixels_per_image: int = 1000  # depth-prior samples per image for initialisation (paper §2.1)
    init_max_points: int = 75000  # cap on the initial surfel count (paper §2.1)
    init_opacity: float = 0.1  # 2DGS initial opacity
    sh_degree: int = 3  # 2DGS SH degree, raised by one every 1k of 30k iterations
    dbscan: bool = True  # supplementary §2: DBSCAN pruning of floaters
    dbscan_with_masks: bool = False  # also prune when masks composite a random background (floaters already cost photometric loss there; stage1/pruning.py)
    dbscan_k: int = 4  # k-NN and DBSCAN min_samples (supplementary §2)
    dbscan_eps_percentile: float = 90.0  # eps = this percentile of k-NN distances (supplementary §2)
    dbscan_merge_clones: bool = True  # merge centres per voxel of the median surfel scale first (clone clumps; stage1/pruning.py)
    position_lr_decay: Literal["stretched", "cut"] = "stretched"  # a run shorter than 30k: 2DGS's position decay (1.6e-4 -> 1.6e-6) stretched over it, or the paper's curve cut at the run's end (not in the paper; identical at 30k)
    schedule: PaperSchedule = field(default_factory=PaperSchedule)  # step numbers for 30k, scaled to the run
    densify_window: Literal["auto", "views", "scaled"] = "auto"  # densification interval of a short run: "scaled" as every step (paper proportions), "views" at least one pass over the training views (stage1/schedule.py, not in the paper); auto = views without masks, scaled with them
    densify_window_passes: float = 1.0  # the "views" window in passes over the training views (not in the paper; stage1/schedule.py): 0.5 densifies twice per pass
    lambda_opacity_entropy: float = 0.0  # not in 2D-SuGaR: SuGaR's coarse-stage opacity entropy (0.1 there) on the visible surfels from the end of densification for 2000 paper steps, then the surfels below opacity 0.5 pruned (stage1/schedule.py entropy_until); 0 = off
    densify_weighting: Literal["gradient", "curvature"] = "gradient"  # 2DGS: clone/split by the mean view-space gradient; "curvature" (not in the paper) weights each view's gradient by (1 + κ/κ̄)/2 of the prior normals' curvature at the surfel's pixel (mean 1 over the view; stage1/curvature.py)
    density: DensityConfig = field(default_factory=DensityConfig)  # 2DGS densification constants
    mask_rgb_loss: bool = False  # splatfacto-style: drop masked-out pixels from Lp (2DGS trains unmasked)
    mask_boundary_px: int = 0  # pixels within this many of a binary mask's edge are left out of Lp under a random background (stage1/background.py)
    background_color: Tuple[float, float, float] = (0.0, 0.0, 0.0)  # 2DGS: black background (eval, and training unless random)
    background_mode: Literal["auto", "fixed", "random", "sky"] = "auto"  # training background: "random" (2DGS --random_background) composites the target by alpha/mask; "sky" = a learned sky behind the surfels (stage1/sky.py, not in the paper); "auto" = random iff the scene has masks, else fixed
    sky_sh_degree: int = 3  # SH degree of the learned sky (background_mode sky)
    lambda_sky_alpha: float = 0.0  # background_mode sky: weight of a BCE of the alpha against the prior's sky (0 beyond the far limit, 1 where a prior depth is; Street Gaussians' sky opacity loss uses 0.05; not in the paper; stage1/sky.py)
    sky_alpha_margin_px: int = 3  # pixels this close to the prior's sky edge are left out of the sky alpha term (blurred prior edges)
    surfel_lowpass: Literal["2dgs", "coverage", "none"] = "2dgs"  # 2DGS Eq. 11 filter as is, scaled by the surfel's footprint, or none (rasterize_surfels lowpass)
    layer_tolerance_px: float = 0.0  # > 0: EWA surface splatting's fuzzy z-buffer for the colour, layers this many pixel footprints deep (rasterize_surfels layer_tolerance = px / fx); 0 = 2DGS's sort-order blending
    layer_anchor: Literal["nearest", "median"] = "nearest"  # where a pixel's layer lies: behind its nearest surfel, or around its median depth with the surfels in front composited in front of it (rasterize_surfels layer_anchor)
    near_plane: float = 0.01  # surfel/intersection near cull in nerfstudio's normalised frame
    far_plane: float = 100.0  # far cull; also normalises the distortion depth
    mesh_after_train: bool = True  # paper §2.2: write RUN/stage1_mesh.ply (original frame) after training
    mesh: MeshExtractionConfig = field(default_factory=MeshExtractionConfig)  # TSDF mesh extraction settings
    seed: int = 0  # initialisation sampling; split noise is seeded by (seed, step), so resuming repeats it


ENTROPY_PRUNE_OPACITY = 0.5  # SuGaR prune_hard_opacity_threshold, after its entropy window


def _view_matrices(camera: Cameras) -> Tuple[Tensor, Tensor, Tensor, int, int]:
    """(world-to-camera in OpenCV axes, camera-to-world rotation, K, width, height) of a 1-camera batch."""
    if not isinstance(camera, Cameras):
        raise ValueError("sugar2d renders whole cameras: get_outputs expects a Cameras object, not a RayBundle")
    c2w = torch.eye(4, dtype=torch.float32, device=camera.device)
    c2w[:3] = camera.camera_to_worlds.reshape(-1, 3, 4)[0]
    c2w = c2w @ torch.as_tensor(FLIP_YZ, dtype=torch.float32, device=camera.device)
    K = camera.get_intrinsics_matrices().reshape(-1, 3, 3)[0].to(torch.float32)
    return torch.linalg.inv(c2w), c2w[:3, :3], K, int(camera.width.reshape(-1)[0]), int(camera.height.reshape(-1)[0])


def _normal_image(normal: Tensor) -> Tensor:
    """[-1,1] normals as a [0,1] image (unit length where non-zero)."""
    n = normal / normal.norm(dim=-1, keepdim=True).clamp_min(1e-8)
    return torch.where(normal.norm(dim=-1, keepdim=True) > 0, n * 0.5 + 0.5, torch.zeros_like(n))


class Sugar2DModel(Model):
    """2DGS surfels trained with the 2D-SuGaR priors."""

    config: Sugar2DModelConfig

    def __init__(self, *args, seed_points: Optional[Tuple[Tensor, Tensor]] = None, **kwargs) -> None:
        self.seed_points = seed_points
        super().__init__(*args, **kwargs)

    # --- construction -------------------------------------------------------------------------
    def populate_modules(self) -> None:
        if self.config.lambda_multiview < 0 or self.config.multiview_pixels < 1:
            raise ValueError("pipeline.model.lambda_multiview / multiview_pixels: expected a weight >= 0 and at least "
                             f"1 pixel, got {self.config.lambda_multiview} / {self.config.multiview_pixels}")
        if not self.config.densify_window_passes > 0:
            raise ValueError("pipeline.model.densify_window_passes: expected a positive fraction of a pass over the "
                             f"training views, got {self.config.densify_window_passes}")
        density = self.config.density
        if density.facet_sagitta_px < 0 or density.facet_min_sigma_px < 0:
            raise ValueError("pipeline.model.density.facet_sagitta_px / facet_min_sigma_px: expected values >= 0 "
                             f"(pixels), got {density.facet_sagitta_px} / {density.facet_min_sigma_px}")
        if self.config.mesh.border is not None:  # refused now, not after training
            check_border(self.config.mesh.border, self.config.mesh.border_min_views)
        for name, used in (("init_drop_unconfirmed", self.config.init_drop_unconfirmed),
                           ("init_sweep_surface", self.config.init_sweep_surface != "plane"),
                           ("init_sweep_min_ncc", self.config.init_sweep_min_ncc != PH_MIN_NCC),
                           ("init_sweep_fill", self.config.init_sweep_fill != "prior")):
            if used and self.config.init_depth_correction != "photometric":
                raise ValueError(f"pipeline.model.{name}: needs init_depth_correction 'photometric' "
                                 f"(got {self.config.init_depth_correction!r})")
        init = self._initial_points()
        n = len(init.means)
        means = torch.as_tensor(init.means, dtype=torch.float32)
        scales = torch.log(torch.as_tensor(knn_scales(init.means), dtype=torch.float32))[:, None].repeat(1, 2)
        gen = torch.Generator().manual_seed(self.config.seed)
        quats = torch.rand(n, 4, generator=gen)  # 2DGS: uniform random rotations for unoriented points
        if init.normals is not None:
            oriented = np.isfinite(init.normals).all(axis=1)
            if oriented.any():
                quats[torch.as_tensor(oriented)] = torch.as_tensor(quats_from_normals(init.normals[oriented]), dtype=torch.float32)
        colors = torch.as_tensor(init.colors, dtype=torch.float32).clamp(0, 1)
        dim_sh = (self.config.sh_degree + 1) ** 2
        o = self.config.init_opacity
        self.gauss_params = nn.ParameterDict({
            "means": nn.Parameter(means),
            "scales": nn.Parameter(scales),
            "quats": nn.Parameter(quats),
            "features_dc": nn.Parameter((colors - 0.5) / SH_C0),
            "features_rest": nn.Parameter(torch.zeros(n, dim_sh - 1, 3)),
            "opacities": nn.Parameter(torch.full((n, 1), float(np.log(o / (1 - o))))),
        })
        self.density_stats = DensityStats(n)
        self.register_buffer("schedule_total", torch.zeros((), dtype=torch.long))
        self.register_buffer("background", torch.tensor(self.config.background_color, dtype=torch.float32))
        metadata = self.kwargs.get("metadata") or {}
        self.random_background = uses_random_background(self.config.background_mode, metadata)
        self.densify_window = densify_window(self.config.densify_window, metadata)
        self.sky = SkyBackground(self.config.sky_sh_degree) if self.config.background_mode == "sky" else None
        if self.config.lambda_sky_alpha > 0 and self.sky is None:
            raise ValueError("pipeline.model.lambda_sky_alpha: the sky alpha term needs background_mode 'sky' "
                             f"(got {self.config.background_mode!r})")
        self.dbscan_active = dbscan_applies(self.config.dbscan, self.config.dbscan_with_masks, self.random_background,
                                            bool(metadata.get("has_masks", False)))
        if self.config.dbscan and not self.dbscan_active:
            CONSOLE.log("sugar2d: DBSCAN pruning skipped: the masks composite a random background "
                        "(--pipeline.model.dbscan-with-masks True runs it anyway)")
        self.step = 0
        self.extent = 1.0
        self.optimizers: Dict[str, torch.optim.Optimizer] = {}
        self._last_render: Optional[tuple] = None
        self._last_view: Optional[tuple] = None
        self._densify_weights: Optional[Tensor] = None  # this step's per-surfel weights (densify_weighting)
        self._facet_sagitta: Optional[Tuple[Tensor, Tensor]] = None  # this step's (sagitta, σ) in px (facet split)
        self._curvature_maps: Dict[int, Tuple[Tensor, Tensor]] = {}  # per training image: κ, (1 + κ/κ̄)/2
        self._last_rotation: Optional[Tensor] = None
        self.training_views: Optional[TrainingViews] = None  # lambda_multiview: set by get_training_callbacks
        CONSOLE.log(f"sugar2d: {n} initial surfels ({len(self._sfm()[0])} SfM points)")

    def _sfm(self) -> Tuple[np.ndarray, np.ndarray]:
        if self.seed_points is None:
            return np.zeros((0, 3)), np.zeros((0, 3))
        xyz, rgb = self.seed_points
        rgb = rgb.float().cpu().numpy()
        return xyz.float().cpu().numpy(), rgb / 255.0 if rgb.max() > 1.0 else rgb

    def _initial_points(self) -> InitPoints:
        metadata = self.kwargs.get("metadata", {}) or {}
        uses_views = self.config.init_depth_samples or self.config.init_normals
        users = [name for name, used in (("init_depth_samples", self.config.init_depth_samples),
                                         ("init_normals", self.config.init_normals),
                                         ("lambda_normal_prior", self.config.lambda_normal_prior > 0),
                                         ("lambda_sky_alpha", self.config.lambda_sky_alpha > 0),
                                         ("densify_weighting curvature", self.config.densify_weighting == "curvature"),
                                         ("density.facet_sagitta_px", self.config.density.facet_sagitta_px > 0))
                 if used]
        if users and "prior_views" not in metadata:
            raise ValueError(f"pipeline.model: {' / '.join(users)} need prior maps, "
                             "but the datamanager serves none (pipeline.datamanager.load_priors is off)")
        if self.config.normal_prior_confidence and metadata.get("has_prior_confidence") is False:
            raise ValueError("pipeline.model.normal_prior_confidence: the scene's priors have no normal confidence "
                             "(priors/confidence/; Metric3D files with a normal_confidence output write it)")
        xyz, rgb = self._sfm()
        provider = metadata.get("prior_views")
        views = provider() if (uses_views and provider is not None) else []
        init = prior_init(views, xyz, rgb, self.config.init_pixels_per_image, self.config.init_max_points,
                          use_depth=self.config.init_depth_samples, use_normals=self.config.init_normals,
                          seed=self.config.seed, correction=self.config.init_depth_correction,
                          skip_depth_edges=self.config.init_skip_depth_edges,
                          drop_unconfirmed=self.config.init_drop_unconfirmed,
                          sweep_surface=self.config.init_sweep_surface,
                          weighting=self.config.init_sample_weighting,
                          sweep_min_ncc=self.config.init_sweep_min_ncc,
                          sweep_fill=self.config.init_sweep_fill)
        if len(init.means) < 4 and "prior_views" in metadata and provider is None:
            # inference mode (no images loaded): the checkpoint replaces these placeholders
            return InitPoints(np.random.default_rng(0).normal(size=(4, 3)), np.full((4, 3), 0.5), None)
        if len(init.means) < 4:
            raise ValueError("initial points: fewer than 4 (the scene has no usable sparse point cloud "
                             "(transforms.json ply_file_path) and no prior-depth samples)")
        return init

    def get_param_groups(self) -> Dict[str, List[nn.Parameter]]:
        groups = {name: [self.gauss_params[name]] for name in PARAM_NAMES}
        if self.sky is not None:
            groups["sky"] = list(self.sky.parameters())
        return groups

    @property
    def num_points(self) -> int:
        return self.gauss_params["means"].shape[0]

    # --- schedule and callbacks ---------------------------------------------------------------
    @property
    def schedule(self) -> RunSchedule:
        total = int(self.schedule_total) or PAPER_ITERATIONS
        views = max(1, round(int(self.num_train_data) * self.config.densify_window_passes)) if self.densify_window == "views" else 0
        return scaled_schedule(total, self.config.schedule, views)

    def configure_schedule(self, total: int) -> None:
        """Fix the run length the schedule scales to (kept across a resume: it is a saved buffer)."""
        if int(self.schedule_total) == 0:
            self.schedule_total.fill_(total)

    def active_sh_degree(self) -> int:
        return min(self.config.sh_degree, self.step // self.schedule.sh_interval)

    def get_training_callbacks(self, training_callback_attributes: TrainingCallbackAttributes) -> List[TrainingCallback]:
        attrs = training_callback_attributes
        trainer = attrs.trainer
        if trainer is not None:
            self.configure_schedule(trainer._start_step + trainer.config.max_num_iterations)
        cameras = attrs.pipeline.datamanager.train_dataset.cameras if attrs.pipeline is not None else None
        if cameras is not None:
            self.extent = scene_extent(cameras.camera_to_worlds[:, :3, 3])
        if self.config.lambda_multiview > 0 and attrs.pipeline is not None:
            self.training_views = TrainingViews.from_arrays(*zip(*attrs.pipeline.datamanager.training_photos()), self.device)
        if attrs.optimizers is not None:
            rescale_position_lr(attrs.optimizers, int(self.schedule_total) or PAPER_ITERATIONS, self.config.position_lr_decay)
        callbacks = [
            TrainingCallback([TrainingCallbackLocation.BEFORE_TRAIN_ITERATION], self.step_cb, args=[attrs.optimizers]),
            TrainingCallback([TrainingCallbackLocation.AFTER_TRAIN_ITERATION], self.density_step),
        ]
        if self.config.lambda_opacity_entropy > 0:
            callbacks.append(TrainingCallback([TrainingCallbackLocation.AFTER_TRAIN_ITERATION], self.entropy_prune,
                                              iters=(self.schedule.entropy_until,)))
        if self.dbscan_active:
            callbacks.append(TrainingCallback([TrainingCallbackLocation.AFTER_TRAIN_ITERATION], self.dbscan_prune,
                                              iters=(self.schedule.dbscan_at,)))
        if self.config.mesh_after_train and attrs.pipeline is not None and trainer is not None:
            callbacks.append(TrainingCallback([TrainingCallbackLocation.AFTER_TRAIN], self.write_mesh,
                                              args=[attrs.pipeline, trainer.base_dir]))
        return callbacks

    def step_cb(self, optimizers, step: int) -> None:
        self.step = step
        self.optimizers = optimizers.optimizers if hasattr(optimizers, "optimizers") else optimizers
        self.gauss_params["scales"].requires_grad_(not self.scales_held(step))

    def resets_after(self, step: int) -> bool:
        """Whether the opacities are reset after `step` (2DGS: every interval while densifying)."""
        s = self.schedule
        return self.config.density.opacity_reset and 0 < step < s.densify_until and step % s.opacity_reset_interval == 0

    def last_reset(self, step: int) -> int:
        """The step after which the latest opacity reset before `step` was done; 0 if none was."""
        interval = self.schedule.opacity_reset_interval
        reset = interval * ((step - 1) // interval)
        return reset if self.resets_after(reset) else 0

    def scales_held(self, step: int) -> bool:
        """Whether `step` lies within `density.reset_scale_hold` steps after an opacity reset: with
        every surfel nearly transparent the photometric loss grows them, and on a curved surface
        larger surfels sit further inside (benchmarks/RESULTS.md, surface bias)."""
        reset = self.last_reset(step)
        return reset > 0 and step - reset <= self.config.density.reset_scale_hold

    def update_to_step(self, step: int) -> None:
        self.step = step

    def density_step(self, step: int) -> None:
        """2DGS density control after the optimizer step (statistics from this step's backward)."""
        last, self._last_render = self._last_render, None
        s = self.schedule
        if last is None or step >= s.densify_until:
            return
        means2d, radii, width, height = last
        weights, self._densify_weights = self._densify_weights, None
        facet, self._facet_sagitta = self._facet_sagitta, None
        with torch.no_grad():
            if means2d.grad is not None and len(radii) == self.num_points:
                self.density_stats.accumulate(means2d.grad, radii, width, height, weights, facet)
            if step > s.densify_from and step % s.densify_interval == 0:
                reset = self.last_reset(step)
                paused = reset > 0 and step - reset < self.config.density.reset_prune_pause
                counts = densify_and_prune(self.gauss_params, self.optimizers, self.density_stats, self.config.density,
                                           self.extent, prune_opacity=not paused, size_prune=step > s.size_prune_from,
                                           generator=torch.Generator().manual_seed(self.config.seed * 1000003 + step),
                                           facet=facet_candidates(self.gauss_params, self.density_stats, self.config.density))
                flat = f", split for flatness {counts['facet_split']}" if self.config.density.facet_sagitta_px > 0 else ""
                CONSOLE.log(f"step {step}: densify cloned {counts['cloned']}, split {counts['split']}{flat}, "
                            f"pruned {counts['pruned']} -> {self.num_points} surfels")
            if self.resets_after(step):
                reset_opacity(self.gauss_params, self.optimizers, self.config.density.reset_opacity)

    def entropy_prune(self, step: int) -> None:
        """SuGaR after its opacity entropy: the surfels below opacity 0.5 go."""
        with torch.no_grad():
            keep = torch.sigmoid(self.gauss_params["opacities"].detach()[:, 0]) >= ENTROPY_PRUNE_OPACITY
            removed = int((~keep).sum())
            keep_surfels(self.gauss_params, self.optimizers, keep)
            self.density_stats.reset(self.num_points)
        CONSOLE.log(f"step {step}: opacity entropy done, {removed} surfels below opacity {ENTROPY_PRUNE_OPACITY} "
                    f"pruned, {self.num_points} left")

    def opacity_entropy_active(self, step: int) -> bool:
        """Whether `step` lies in the opacity entropy's window (after densification, until entropy_until)."""
        s = self.schedule
        return self.config.lambda_opacity_entropy > 0 and s.densify_until <= step < s.entropy_until

    def dbscan_prune(self, step: int) -> None:
        """Supplementary §2: keep the largest DBSCAN cluster of surfel centres."""
        with torch.no_grad():
            voxel = clone_merge_voxel(self.gauss_params["scales"]) if self.config.dbscan_merge_clones else 0.0
            keep, eps = dbscan_keep_mask(self.gauss_params["means"].detach().cpu().numpy(), self.config.dbscan_k,
                                         self.config.dbscan_eps_percentile, voxel)
            removed = int((~keep).sum())
            keep_surfels(self.gauss_params, self.optimizers, torch.as_tensor(keep, device=self.device))
            self.density_stats.reset(self.num_points)
        CONSOLE.log(f"step {step}: DBSCAN pruning (eps {eps:.4g}, k {self.config.dbscan_k}) removed {removed} "
                    f"surfels, {self.num_points} left")

    def write_mesh(self, pipeline, run_dir, step: int) -> None:
        """Paper §2.2 at the end of stage 1: TSDF mesh of the training views -> RUN/stage1_mesh.ply."""
        outputs = pipeline.datamanager.train_dataparser_outputs
        started = time.time()
        try:
            mesh, settings = mesh_from_pipeline(pipeline, self.config.mesh)
        except ValueError as exc:
            CONSOLE.print(f"[bold red]stage-1 mesh not written: {exc}; re-run it with sugar2d-export mesh")
            return
        mesh = mesh_to_original_frame(mesh, outputs.dataparser_transform.numpy(), float(outputs.dataparser_scale))
        path = run_dir / "stage1_mesh.ply"
        write_mesh(mesh, path)
        self.mesh_seconds = time.time() - started  # read by the two-stage trainer (RUN/stage_times.json)
        CONSOLE.log(f"step {step}: stage-1 mesh ({len(mesh.triangles)} triangles, voxel {settings.voxel_size:.4g} in "
                    f"nerfstudio units) written to {path} in the data's original frame")

    # --- rendering ----------------------------------------------------------------------------
    def get_outputs(self, camera: Cameras) -> Dict[str, Tensor]:
        viewmat, rot_c2w, K, width, height = _view_matrices(camera)
        p = self.gauss_params
        sh = torch.cat([p["features_dc"][:, None], p["features_rest"]], dim=1)
        background = (step_background(self.background, self.random_background, self.config.seed, self.step)
                      if self.training else self.background)
        if self.sky is not None:
            background = torch.zeros_like(self.background)
        out = rasterize_surfels(p["means"], p["quats"], torch.exp(p["scales"]), torch.sigmoid(p["opacities"])[:, 0],
                                sh, viewmat, K, width, height, sh_degree=self.active_sh_degree(),
                                background=background, near=self.config.near_plane, far=self.config.far_plane,
                                lowpass=self.config.surfel_lowpass, layer_tolerance=self.config.layer_tolerance_px / float(K[0, 0]),
                                layer_anchor=self.config.layer_anchor)
        rgb = out.rgb
        if self.sky is not None:
            rgb = rgb + (1 - out.alpha) * self.sky(ray_directions(rot_c2w, K, width, height))
        r = self.config.depth_ratio
        surf_depth = (1 - r) * out.depth_expected + r * out.depth_median
        depth_normal = normal_from_depth(surf_depth, viewmat, K) * out.alpha.detach()
        self._last_rotation = rot_c2w.detach()
        outputs = {
            "rgb": rgb.clamp(0, 1) if not self.training else rgb,
            "accumulation": out.alpha,
            "depth": out.depth_median,
            "expected_depth": out.depth_expected,
            "distortion": out.distortion,
        }
        if not (self.training and torch.is_grad_enabled()):  # display images: eval, viewer; not read by the losses
            outputs.update(normal=_normal_image(out.normal.detach()), depth_normal=_normal_image(depth_normal.detach()))
        if self.training:
            self._last_render = (out.means2d, out.radii, width, height)
            self._last_view = (viewmat.detach(), K)
            outputs.update(normal_world=out.normal, depth_normal_world=depth_normal, normal_camera=out.normal @ rot_c2w,
                           surface_depth=surf_depth, background=background)
            if self.config.depth_normal_edge_cos > 0:
                outputs["depth_normal_weight"] = depth_edge_weight(depth_normal, ray_directions(rot_c2w, K, width, height),
                                                                   self.config.depth_normal_edge_cos)[..., None]  # [H,W,1], an image
        return outputs

    @torch.no_grad()
    def get_outputs_for_camera(self, camera: Cameras, obb_box=None) -> Dict[str, Tensor]:
        return self.get_outputs(camera.to(self.device))

    # --- losses and metrics -------------------------------------------------------------------
    def _gt(self, batch: Dict, outputs: Optional[Dict] = None) -> Tensor:
        return training_target(batch, outputs, self.background, self.random_background, self.device)

    def _mask(self, batch: Dict) -> Optional[Tensor]:
        return batch["mask"].to(self.device).float() if "mask" in batch else None

    def get_metrics_dict(self, outputs: Dict, batch: Dict) -> Dict[str, Tensor]:
        return {"psnr": psnr(outputs["rgb"].detach(), self._gt(batch, outputs)), "gaussian_count": torch.tensor(float(self.num_points))}

    def _curvature_maps_of(self, batch: Dict) -> Tuple[Tensor, Tensor]:
        """κ [H,W] (rad/px) of the batch's prior normals and its weights (1 + κ/κ̄)/2 (κ 0 and weight 1
        without a prior), cached per image."""
        idx = int(batch["image_idx"])
        if idx not in self._curvature_maps:
            normal = batch["prior_normal"].cpu().numpy().astype(np.float64)
            valid = np.linalg.norm(normal, axis=-1) > 0.5
            kappa = normal_curvature(normal, valid)
            self._curvature_maps[idx] = tuple(torch.as_tensor(m, dtype=torch.float32, device=self.device)
                                              for m in (kappa, curvature_weights(kappa, valid)))
        return self._curvature_maps[idx]

    def get_loss_dict(self, outputs: Dict, batch: Dict, metrics_dict: Optional[Dict] = None) -> Dict[str, Tensor]:
        if self.training and self._last_view is not None and self.step < self.schedule.densify_until:
            viewmat, K = self._last_view
            means = self.gauss_params["means"].detach()
            if self.config.densify_weighting == "curvature":
                self._densify_weights = pixel_weights(self._curvature_maps_of(batch)[1], means, viewmat, K)
            if self.config.density.facet_sagitta_px > 0:
                self._facet_sagitta = view_sagitta(self._curvature_maps_of(batch)[0], means,
                                                   torch.exp(self.gauss_params["scales"].detach()), viewmat, K)
        gt = loss_target(batch, outputs, self.background, self.random_background, self.device, self.config.mask_boundary_px)
        mask, s = self._mask(batch), self.schedule
        losses = {"photometric": photometric_loss(outputs["rgb"], gt, self.config.lambda_dssim,
                                                  mask if self.config.mask_rgb_loss else None)}
        if self.config.lambda_normal_prior > 0:
            prior = batch["prior_normal"].to(self.device)
            valid = (prior.norm(dim=-1) > 0.5).float()
            if self.config.normal_prior_confidence:
                valid = valid * batch["prior_confidence"][..., 0].to(self.device)  # a κ-weighted mean of 1 - N·Ñ
            if mask is not None:
                valid = valid * mask[..., 0]
            losses["normal_prior"] = self.config.lambda_normal_prior * normal_prior_loss(outputs["normal_camera"], prior, valid)
        if self.config.lambda_depth_normal > 0 and self.step >= s.depth_normal_from:
            losses["depth_normal"] = self.config.lambda_depth_normal * depth_normal_loss(
                outputs["normal_world"], outputs["depth_normal_world"],
                outputs["depth_normal_weight"][..., 0] if "depth_normal_weight" in outputs else None)
        if self.config.lambda_distortion > 0 and self.step >= s.distortion_from:
            losses["distortion"] = self.config.lambda_distortion * distortion_loss(outputs["distortion"])
        if self.config.lambda_multiview > 0 and self.training and self.step >= s.depth_normal_from:
            if self.training_views is None:
                raise ValueError("pipeline.model.lambda_multiview: the training views were not loaded (no pipeline)")
            gen = torch.Generator().manual_seed(self.config.seed * 1000003 + self.step)
            losses["multiview"] = self.config.lambda_multiview * multiview_ncc_loss(
                outputs["surface_depth"], outputs["normal_camera"], outputs["accumulation"], int(batch["image_idx"]), self.training_views,
                self.config.multiview_pixels, gen, self.config.multiview_surface)
        if self.opacity_entropy_active(self.step) and self._last_render is not None:
            visible = self._last_render[1] > 0
            losses["opacity_entropy"] = self.config.lambda_opacity_entropy * opacity_entropy(
                torch.sigmoid(self.gauss_params["opacities"][visible, 0]))
        if self.sky is not None and self.config.lambda_sky_alpha > 0:  # setup checked the priors are served
            target, weight = sky_labels(batch["prior_depth"].to(self.device), self.config.sky_alpha_margin_px)
            losses["sky_alpha"] = self.config.lambda_sky_alpha * sky_alpha_loss(outputs["accumulation"], target, weight)
        return losses

    def get_image_metrics_and_images(self, outputs: Dict, batch: Dict) -> Tuple[Dict[str, float], Dict[str, Tensor]]:
        gt = self._gt(batch)
        rgb = outputs["rgb"].clamp(0, 1)
        metrics = {"psnr": float(psnr(rgb, gt)), "ssim": float(ssim(rgb, gt))}
        images = {
            "img": torch.cat([gt, rgb], dim=1),
            "normal": torch.cat([outputs["normal"], outputs["depth_normal"]], dim=1),
            "depth": colormaps.apply_depth_colormap(outputs["depth"], accumulation=outputs["accumulation"]),
            "distortion": colormaps.apply_colormap(outputs["distortion"] / outputs["distortion"].max().clamp_min(1e-8)),
        }
        if "prior_normal" in batch and self._last_rotation is not None:
            prior_world = batch["prior_normal"].to(self.device) @ self._last_rotation.T
            images["prior_normal"] = torch.cat([_normal_image(prior_world), outputs["normal"]], dim=1)
        return metrics, images

    # --- checkpoints --------------------------------------------------------------------------
    def load_state_dict(self, state_dict, strict: bool = True, **kwargs):  # type: ignore[override]
        """Resize the surfel tensors in place to the checkpoint's count, then load (see module doc)."""
        for name, param in self.gauss_params.items():
            key = f"gauss_params.{name}"
            if key in state_dict:
                param.data = torch.empty_like(state_dict[key], device=param.device)
        if "gauss_params.means" in state_dict:
            self.density_stats.reset(state_dict["gauss_params.means"].shape[0])
        if "density_stats.count" in state_dict:  # a checkpoint written before the facet split's statistics
            state_dict = dict(state_dict)
            for name in ("sagitta_sum", "sigma_px_sum"):
                state_dict.setdefault(f"density_stats.{name}", torch.zeros_like(state_dict["density_stats.count"]))
        return super().load_state_dict(state_dict, strict=strict, **kwargs)


def rescale_position_lr(optimizers, total: int, decay: Literal["stretched", "cut"] = "stretched") -> None:
    """Fit exponential-decay schedulers built for the paper's 30k to the run's `total` steps:
    "stretched" over them (the same start and end rates), or "cut" (the paper's curve followed to
    step `total`, so it ends at the rate the paper has there). The scheduler's position is kept (so a
    resumed run continues on the same curve)."""
    for name, cfg in optimizers.config.items():
        sched_cfg = cfg.get("scheduler")
        if not isinstance(sched_cfg, ExponentialDecaySchedulerConfig) or sched_cfg.max_steps == total:
            continue
        if name not in optimizers.schedulers:
            continue
        old = optimizers.schedulers[name]
        final = sched_cfg.lr_final
        if decay == "cut" and final is not None:
            lr_init = cfg["optimizer"].lr
            w = sched_cfg.warmup_steps  # the decay runs from the end of the warm-up
            final = lr_init * (final / lr_init) ** ((total - w) / (sched_cfg.max_steps - w))
        new_cfg = replace(sched_cfg, max_steps=total, lr_final=final)
        new = new_cfg.setup().get_scheduler(optimizer=optimizers.optimizers[name], lr_init=cfg["optimizer"].lr)
        new.last_epoch = old.last_epoch
        for group, lam, base in zip(new.optimizer.param_groups, new.lr_lambdas, new.base_lrs):
            group["lr"] = base * lam(max(new.last_epoch, 0))
        optimizers.schedulers[name] = new
