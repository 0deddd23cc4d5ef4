"""Stage-2 model of sugar2d: joint refinement of the stage-1 mesh and one thin Gaussian per triangle.

`populate_modules` reads the stage-1 mesh (`RUN/stage1_mesh.ply`, the data's original frame) and
maps it into nerfstudio's frame with the run's own dataparser transform; optionally decimates it
(quadric, Open3D) to `target_faces`; binds one Gaussian per triangle (`binding.py`). The loss is
Lr = Lp + γ L_lap + δ L_nc with γ = 5.0, δ = 0.1 (`mesh_losses.py`).

Units: `thickness` (third scale at the start, 1e-3) is in nerfstudio's normalised frame, where the
cameras fit in [-1, 1]³ (DTU-like captures then behave like the paper's unit-sphere scenes).
Vertex learning rate: SuGaR scales it by 10 r / √V (r = camera extent, V = vertices). nerfstudio
builds optimizers from fixed config learning rates, so the vertices are parameterised as
V = V0 + (10 r / √V) · offset, which gives the offset's Adam steps exactly that scale.
`strict_2d` renders 2DGS surfels on the triangles instead (Table 3 of the paper), optionally with
the 2DGS depth-normal and distortion terms (`strict_2d_regularizers`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Literal, Optional, Tuple, Type

import numpy as np
import open3d as o3d
import torch
from nerfstudio.cameras.cameras import Cameras
from nerfstudio.engine.callbacks import TrainingCallback, TrainingCallbackAttributes, TrainingCallbackLocation
from nerfstudio.models.base_model import Model, ModelConfig
from nerfstudio.utils.rich_utils import CONSOLE
from torch import Tensor, nn

from rasterizer_cuda import normal_from_depth, rasterize_gaussians, rasterize_surfels
from sugar2d_method.frames import to_original_frame
from sugar2d_method.stage1.density import scene_extent
from sugar2d_method.stage1.losses import depth_normal_loss, distortion_loss, photometric_loss, psnr, ssim
from sugar2d_method.stage1.background import loss_target, step_background, training_target, uses_random_background
from sugar2d_method.stage1.model import _normal_image, _view_matrices, rescale_position_lr

from sugar2d_method.stage1.ply import write_gaussians_ply

from .binding import face_frames, initial_log_scales, vertex_normals
from .mesh_losses import MeshTopology, laplacian_loss, mesh_topology, normal_consistency_loss

PARAM_NAMES = ("vertex_offsets", "angles", "scales", "features_dc", "features_rest", "opacities")
SH_C0 = 0.28209479177387814
PAPER_ITERATIONS = 8000  # paper §2.2: 8k refinement iterations


@dataclass
class RefineModelConfig(ModelConfig):
    """Stage-2 (mesh + bound Gaussians) configuration, paper defaults."""

    _target: Type = field(default_factory=lambda: RefineModel)
    stage1_run: Optional[Path] = None  # the stage-1 run folder holding stage1_mesh.ply
    mesh: Optional[Path] = None  # or an explicit mesh in the data's original frame (overrides stage1_run)
    target_faces: int = 0  # quadric decimation to this many faces first (0 = keep the mesh as is)
    keep_seen: bool = False  # the stage-1 mesh's clean-up kept the components the views see (set from the stage-1 run); sugar2d-export keeps them too
    vertex_motion: Literal["free", "normal"] = "free"  # SuGaR: vertices move freely; "normal": each along its initial normal only
    thickness: float = 1e-3  # paper: third scale 1e-3 (nerfstudio normalised units), learnable
    lambda_dssim: float = 0.2  # Lp = 0.8 L1 + 0.2 D-SSIM
    lambda_laplacian: float = 5.0  # γ, uniform Laplacian smoothing (paper §2.2)
    lambda_normal_consistency: float = 0.1  # δ, mesh normal consistency (paper §2.2)
    strict_2d: bool = False  # Table 3 "strict 2D": surfels on the triangles (rasterize_surfels)
    strict_2d_regularizers: bool = False  # strict 2D with the 2DGS depth-normal / distortion terms
    lambda_depth_normal: float = 0.05  # 2DGS λc, strict 2D with regularisers only
    lambda_distortion: float = 1000.0  # 2DGS λd, strict 2D with regularisers only
    sh_degree: int = 3  # SH degree, raised by one every 1k of the 8k iterations (SuGaR)
    init_opacity: float = 0.1  # SuGaR: bound Gaussians start at opacity 0.1
    mask_rgb_loss: bool = False  # drop masked-out pixels from Lp
    mask_boundary_px: int = 0  # as stage 1 (`Sugar2DModelConfig.mask_boundary_px`)
    background_color: Tuple[float, float, float] = (0.0, 0.0, 0.0)  # as stage 1: black (eval, and training unless random)
    background_mode: Literal["auto", "fixed", "random"] = "auto"  # as stage 1 (`Sugar2DModelConfig.background_mode`)
    seed: int = 0  # seeds the random background colours by (seed, step)
    antialiased: bool = False  # 3DGS EWA with its 0.3 px² dilation as is, or with Mip-Splatting's opacity compensation (rasterize_gaussians antialiased)
    surfel_lowpass: Literal["2dgs", "coverage", "none"] = "2dgs"  # strict 2D: the surfel filter (as stage 1's surfel_lowpass)
    layer_tolerance_px: float = 0.0  # > 0: EWA surface splatting's fuzzy z-buffer, layers this many pixel footprints deep (rasterize_* layer_tolerance = px / fx), instead of sort-order blending (not in the paper; slower)
    near_plane: float = 0.01
    far_plane: float = 100.0


def load_stage1_mesh(cfg: RefineModelConfig, transform: np.ndarray, scale: float) -> o3d.geometry.TriangleMesh:
    """The stage-1 mesh in nerfstudio's frame (x_ns = scale (R x + t)), decimated if asked."""
    path = cfg.mesh if cfg.mesh is not None else (Path(cfg.stage1_run) / "stage1_mesh.ply" if cfg.stage1_run else None)
    if path is None:
        raise ValueError("pipeline.model.stage1-run: the refinement needs a stage-1 run folder (with stage1_mesh.ply) "
                         "or pipeline.model.mesh")
    if not Path(path).is_file():
        raise ValueError(f"{path}: stage-1 mesh not found (train stage 1 first, or write it with sugar2d-export mesh)")
    mesh = o3d.io.read_triangle_mesh(str(path))
    if len(mesh.triangles) == 0:
        raise ValueError(f"{path}: not a readable triangle mesh")
    if cfg.target_faces and len(mesh.triangles) > cfg.target_faces:
        mesh = mesh.simplify_quadric_decimation(target_number_of_triangles=cfg.target_faces)
    mesh.remove_degenerate_triangles()
    mesh.remove_unreferenced_vertices()
    R, t = np.asarray(transform)[:3, :3], np.asarray(transform)[:3, 3]
    mesh.vertices = o3d.utility.Vector3dVector(scale * (np.asarray(mesh.vertices) @ R.T + t))
    return mesh


def rotmat_to_quat(R: Tensor) -> Tensor:
    """Differentiable (w,x,y,z) quaternions of rotation matrices [N,3,3] (largest-component branch)."""
    m00, m11, m22 = R[:, 0, 0], R[:, 1, 1], R[:, 2, 2]
    cands = torch.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], dim=1)
    k = cands.argmax(dim=1)
    s = torch.sqrt(cands.gather(1, k[:, None])[:, 0].clamp_min(1e-12)) * 2
    qs = [
        torch.stack([s / 4, (R[:, 2, 1] - R[:, 1, 2]) / s, (R[:, 0, 2] - R[:, 2, 0]) / s, (R[:, 1, 0] - R[:, 0, 1]) / s], 1),
        torch.stack([(R[:, 2, 1] - R[:, 1, 2]) / s, s / 4, (R[:, 0, 1] + R[:, 1, 0]) / s, (R[:, 0, 2] + R[:, 2, 0]) / s], 1),
        torch.stack([(R[:, 0, 2] - R[:, 2, 0]) / s, (R[:, 0, 1] + R[:, 1, 0]) / s, s / 4, (R[:, 1, 2] + R[:, 2, 1]) / s], 1),
        torch.stack([(R[:, 1, 0] - R[:, 0, 1]) / s, (R[:, 0, 2] + R[:, 2, 0]) / s, (R[:, 1, 2] + R[:, 2, 1]) / s, s / 4], 1),
    ]
    q = torch.stack(qs, dim=1).gather(1, k[:, None, None].expand(-1, 1, 4))[:, 0]
    return q


class RefineModel(Model):
    """Mesh vertices and triangle-bound thin Gaussians, optimised together."""

    config: RefineModelConfig

    def populate_modules(self) -> None:
        metadata = self.kwargs.get("metadata", {}) or {}
        if "dataparser_transform" not in metadata:
            raise ValueError("sugar2d-refine needs the sugar2d datamanager (it passes the dataparser transform)")
        self.transform = np.asarray(metadata["dataparser_transform"], dtype=np.float64)
        self.scale = float(metadata["dataparser_scale"])
        mesh = load_stage1_mesh(self.config, self.transform, self.scale)
        v0 = torch.as_tensor(np.asarray(mesh.vertices), dtype=torch.float32)
        faces = torch.as_tensor(np.asarray(mesh.triangles), dtype=torch.long)
        n_faces = len(faces)
        extent = scene_extent(torch.as_tensor(metadata.get("camera_centers", np.zeros((1, 3))), dtype=torch.float32))
        self.register_buffer("base_vertices", v0)
        self.register_buffer("faces", faces)
        if self.config.vertex_motion not in ("free", "normal"):
            raise ValueError(f"vertex_motion: expected 'free' or 'normal', got {self.config.vertex_motion!r}")
        self.register_buffer("base_normals", vertex_normals(v0, faces), persistent=False)
        self.register_buffer("vertex_lr_scale", torch.tensor(10.0 * extent / math.sqrt(max(len(v0), 1))))
        self.register_buffer("schedule_total", torch.zeros((), dtype=torch.long))
        self.register_buffer("background", torch.tensor(self.config.background_color, dtype=torch.float32))
        self.random_background = uses_random_background(self.config.background_mode, self.kwargs.get("metadata") or {})
        if mesh.has_vertex_colors():
            vc = torch.as_tensor(np.asarray(mesh.vertex_colors), dtype=torch.float32)
            colors = vc[faces].mean(dim=1)
        else:
            colors = torch.full((n_faces, 3), 0.5)
        log_scales = initial_log_scales(v0, faces, self.config.thickness)
        if self.config.strict_2d:
            log_scales = log_scales[:, :2]
        o = self.config.init_opacity
        self.gauss_params = nn.ParameterDict({
            "vertex_offsets": nn.Parameter(torch.zeros(len(v0), 1 if self.config.vertex_motion == "normal" else 3)),
            "angles": nn.Parameter(torch.tensor([[1.0, 0.0]]).repeat(n_faces, 1)),
            "scales": nn.Parameter(log_scales),
            "features_dc": nn.Parameter((colors - 0.5) / SH_C0),
            "features_rest": nn.Parameter(torch.zeros(n_faces, (self.config.sh_degree + 1) ** 2 - 1, 3)),
            "opacities": nn.Parameter(torch.full((n_faces, 1), float(np.log(o / (1 - o))))),
        })
        self.topology: MeshTopology = mesh_topology(faces, len(v0))
        self.step = 0
        self._last_rotation: Optional[Tensor] = None
        CONSOLE.log(f"sugar2d-refine: {len(v0)} vertices, {n_faces} triangle-bound Gaussians "
                    f"({'strict 2D surfels' if self.config.strict_2d else 'thin 3D Gaussians'})")

    @property
    def vertices(self) -> Tensor:
        offsets = self.gauss_params["vertex_offsets"]
        if self.config.vertex_motion == "normal":
            offsets = offsets * self.base_normals
        return self.base_vertices + self.vertex_lr_scale * offsets

    @property
    def num_points(self) -> int:
        return self.faces.shape[0]

    def get_param_groups(self) -> Dict[str, List[nn.Parameter]]:
        return {name: [self.gauss_params[name]] for name in PARAM_NAMES}

    # --- schedule -----------------------------------------------------------------------------
    def active_sh_degree(self) -> int:
        total = int(self.schedule_total) or PAPER_ITERATIONS
        interval = max(1, round(1000 * total / PAPER_ITERATIONS))
        return min(self.config.sh_degree, self.step // interval)

    def get_training_callbacks(self, training_callback_attributes: TrainingCallbackAttributes) -> List[TrainingCallback]:
        trainer = training_callback_attributes.trainer
        if trainer is not None and int(self.schedule_total) == 0:
            self.schedule_total.fill_(trainer._start_step + trainer.config.max_num_iterations)
        if training_callback_attributes.optimizers is not None:
            rescale_position_lr(training_callback_attributes.optimizers, int(self.schedule_total) or PAPER_ITERATIONS)
        callbacks = [TrainingCallback([TrainingCallbackLocation.BEFORE_TRAIN_ITERATION], self.step_cb)]
        if trainer is not None:
            callbacks.append(TrainingCallback([TrainingCallbackLocation.AFTER_TRAIN], self.write_outputs,
                                              args=[trainer.base_dir]))
        return callbacks

    def step_cb(self, step: int) -> None:
        self.step = step

    def update_to_step(self, step: int) -> None:
        self.step = step

    # --- rendering ----------------------------------------------------------------------------
    def _bound(self) -> Tuple[Tensor, Tensor]:
        return face_frames(self.vertices, self.faces, self.gauss_params["angles"])

    def get_outputs(self, camera: Cameras) -> Dict[str, Tensor]:
        viewmat, rot_c2w, K, width, height = _view_matrices(camera)
        p = self.gauss_params
        means, R = self._bound()
        sh = torch.cat([p["features_dc"][:, None], p["features_rest"]], dim=1)
        opac = torch.sigmoid(p["opacities"])[:, 0]
        background = (step_background(self.background, self.random_background, self.config.seed, self.step)
                      if self.training else self.background)
        common = dict(sh_degree=self.active_sh_degree(), background=background, near=self.config.near_plane,
                      far=self.config.far_plane, layer_tolerance=self.config.layer_tolerance_px / float(K[0, 0]))
        self._last_rotation = rot_c2w.detach()
        if self.config.strict_2d:
            out = rasterize_surfels(means, rotmat_to_quat(R), torch.exp(p["scales"]), opac, sh, viewmat, K, width,
                                    height, lowpass=self.config.surfel_lowpass,
                                    **common)
            distortion = out.distortion
        else:
            # quaternion + scales, not a covariance: the renderer's normal is then the smallest-scale
            # axis; from a covariance it would need an eigen-decomposition, whose gradient is NaN for
            # the equal in-plane scales every bound Gaussian starts with
            out = rasterize_gaussians(means, rotmat_to_quat(R), torch.exp(p["scales"]), opac, sh, viewmat, K,
                                      width, height, antialiased=self.config.antialiased,
                                      **common)
            distortion = None
        outputs = {"rgb": out.rgb if self.training else out.rgb.clamp(0, 1), "accumulation": out.alpha,
                   "depth": out.depth_median, "expected_depth": out.depth_expected}
        if not (self.training and torch.is_grad_enabled()):  # display image: eval, viewer; not read by the losses
            outputs["normal"] = _normal_image(out.normal.detach())
        if distortion is not None:
            outputs["distortion"] = distortion
        if self.training:
            outputs["background"] = background
        if self.training and self.config.strict_2d_regularizers:
            depth_normal = normal_from_depth(out.depth_median, viewmat, K) * out.alpha.detach()
            outputs.update(normal_world=out.normal, depth_normal_world=depth_normal)
        return outputs

    @torch.no_grad()
    def get_outputs_for_camera(self, camera: Cameras, obb_box=None) -> Dict[str, Tensor]:
        return self.get_outputs(camera.to(self.device))

    # --- losses -------------------------------------------------------------------------------
    def _gt(self, batch: Dict, outputs: Optional[Dict] = None) -> Tensor:
        return training_target(batch, outputs, self.background, self.random_background, self.device)

    def get_metrics_dict(self, outputs: Dict, batch: Dict) -> Dict[str, Tensor]:
        gt = self._gt(batch, outputs)
        return {"psnr": psnr(outputs["rgb"].detach(), gt), "gaussian_count": torch.tensor(float(self.num_points))}

    def get_loss_dict(self, outputs: Dict, batch: Dict, metrics_dict: Optional[Dict] = None) -> Dict[str, Tensor]:
        gt = loss_target(batch, outputs, self.background, self.random_background, self.device, self.config.mask_boundary_px)
        mask = batch["mask"].to(self.device).float() if ("mask" in batch and self.config.mask_rgb_loss) else None
        v = self.vertices
        losses = {"photometric": photometric_loss(outputs["rgb"], gt, self.config.lambda_dssim, mask),
                  "laplacian": self.config.lambda_laplacian * laplacian_loss(v, self.topology),
                  "normal_consistency": self.config.lambda_normal_consistency * normal_consistency_loss(v, self.topology)}
        if self.config.strict_2d and self.config.strict_2d_regularizers:
            losses["depth_normal"] = self.config.lambda_depth_normal * depth_normal_loss(
                outputs["normal_world"], outputs["depth_normal_world"])
            losses["distortion"] = self.config.lambda_distortion * distortion_loss(outputs["distortion"])
        return losses

    def get_image_metrics_and_images(self, outputs: Dict, batch: Dict) -> Tuple[Dict[str, float], Dict[str, Tensor]]:
        gt = self._gt(batch)
        rgb = outputs["rgb"].clamp(0, 1)
        return ({"psnr": float(psnr(rgb, gt)), "ssim": float(ssim(rgb, gt))},
                {"img": torch.cat([gt, rgb], dim=1), "normal": outputs["normal"]})

    # --- outputs ------------------------------------------------------------------------------
    def face_colors(self) -> np.ndarray:
        """[F,3] the view-independent (DC) colour of each triangle's Gaussian, in [0,1]."""
        return (self.gauss_params["features_dc"].detach().cpu().numpy() * SH_C0 + 0.5).clip(0, 1)

    def refined_mesh(self, frame: str = "original") -> o3d.geometry.TriangleMesh:
        """The optimised vertices with the original faces; vertex colours = mean DC colour of the faces."""
        with torch.no_grad():
            v = self.vertices.detach().cpu().numpy().astype(np.float64)
            f = self.faces.cpu().numpy()
            face_rgb = self.face_colors()
        acc = np.zeros((len(v), 3))
        cnt = np.zeros(len(v))
        for k in range(3):
            np.add.at(acc, f[:, k], face_rgb)
            np.add.at(cnt, f[:, k], 1)
        if frame == "original":
            v = to_original_frame(v, self.transform, self.scale)
        mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(v), o3d.utility.Vector3iVector(f))
        mesh.vertex_colors = o3d.utility.Vector3dVector(acc / np.maximum(cnt, 1)[:, None])
        return mesh

    def write_outputs(self, run_dir: Path, step: int) -> None:
        """Stage 2 done: RUN/refined_mesh.ply (original frame) and RUN/refined_gaussians.ply
        (3DGS layout, nerfstudio's normalised frame like every Gaussian export of sugar2d)."""
        from sugar2d_method.mesh.io import write_mesh

        path = Path(run_dir) / "refined_mesh.ply"
        write_mesh(self.refined_mesh("original"), path)
        write_gaussians_ply(self.gaussian_arrays(), Path(run_dir) / "refined_gaussians.ply")
        CONSOLE.log(f"step {step}: refined mesh ({self.num_points} triangles) written to {path} in the data's original "
                    "frame, refined Gaussians beside it")

    @torch.no_grad()
    def gaussian_arrays(self) -> Dict[str, Tensor]:
        """The bound Gaussians as free ones (means, log scales, quaternions, SH, opacity logits)."""
        means, R = self._bound()
        p = self.gauss_params
        return {"means": means, "scales": p["scales"], "quats": rotmat_to_quat(R), "features_dc": p["features_dc"],
                "features_rest": p["features_rest"], "opacities": p["opacities"]}

    def load_state_dict(self, state_dict, strict: bool = True, **kwargs):  # type: ignore[override]
        """Resize parameters and buffers in place to the checkpoint's mesh (see stage1.model)."""
        for name, param in self.gauss_params.items():
            key = f"gauss_params.{name}"
            if key in state_dict:
                param.data = torch.empty_like(state_dict[key], device=param.device)
        for name in ("base_vertices", "faces"):
            if name in state_dict:
                setattr(self, name, torch.empty_like(state_dict[name], device=getattr(self, name).device))
        out = super().load_state_dict(state_dict, strict=strict, **kwargs)
        self.topology = mesh_topology(self.faces, len(self.base_vertices))
        self.base_normals = vertex_normals(self.base_vertices, self.faces)
        return out
