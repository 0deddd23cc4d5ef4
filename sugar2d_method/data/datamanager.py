"""The sugar2d datamanager: full images with their masks and prior depth/normal maps.

- Priors (layout in `priors.py`) are validated once for every image of the scene, then served as
  `prior_depth` [H,W,1] and `prior_normal` [H,W,3] beside `image` (and `mask`). nerfstudio
  undistorts images and rewrites the intrinsics; the priors go through the same undistortion
  (nerfstudio's own function, same camera), so they stay pixel-aligned with what the model sees.
- nerfstudio 1.1.5 switches image caching to "cpu" above 500 training images, and "cpu" caching
  calls `pin_memory()`, which fails without a CUDA driver. On a CPU device this datamanager caches
  on the device itself (the "gpu" path, which just moves tensors to `self.device`).
- `train_dataset.metadata["prior_views"]` is a callable returning the undistorted training views
  (`PriorView`), which the model uses for its prior-guided initialisation; `dataparser_transform`,
  `dataparser_scale` and `camera_centers` let models map files between frames (stage 2 reads the
  stage-1 mesh, which is stored in the data's original frame); `has_masks` picks the models'
  "auto" training background.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Literal, Optional, Tuple, Type

import cv2
import numpy as np
import torch
from nerfstudio.cameras.cameras import Cameras
from nerfstudio.data.datamanagers.full_images_datamanager import (
    FullImageDatamanager,
    FullImageDatamanagerConfig,
    _undistort_image,
)
from nerfstudio.data.dataparsers.base_dataparser import DataparserOutputs
from PIL import Image

from sugar2d_method.frames import FLIP_YZ

from .dataset import Sugar2DDataset
from .priors import PriorFiles, find_prior_files


@dataclass
class PriorView:
    """One undistorted training view, in nerfstudio's normalised world frame (OpenCV camera axes)."""

    K: np.ndarray  # [3,3] pixel intrinsics (pixel centres at +0.5)
    c2w: np.ndarray  # [4,4] camera-to-world, OpenCV axes
    image: np.ndarray  # [H,W,3] float in [0,1]
    depth: np.ndarray  # [H,W] prior z-depth, 0 = none
    normal: np.ndarray  # [H,W,3] prior normal in the camera frame, 0 = none
    mask: Optional[np.ndarray]  # [H,W] bool object mask, or None


@dataclass
class Sugar2DDataManagerConfig(FullImageDatamanagerConfig):
    """Full-image datamanager for sugar2d."""

    _target: Type = field(default_factory=lambda: Sugar2DDataManager)
    load_priors: bool = True  # serve prior depth/normal maps (paper §2.1); off for plain 2DGS
    priors_dir: Optional[Path] = None  # folder with depth/ and normal/; default <data>/priors
    prior_model: Optional[str] = None  # Metric3D ONNX file or name for missing priors (else $SUGAR2D_METRIC3D_ONNX, else metric3d-vit-small)


PLAIN_2DGS_FLAGS = ("--pipeline.datamanager.load-priors False --pipeline.model.lambda-normal-prior 0 "
                    "--pipeline.model.init-depth-samples False --pipeline.model.init-normals False "
                    "(or the method sugar2d-2dgs)")


class Sugar2DDataManager(FullImageDatamanager[Sugar2DDataset]):
    """Full images, masks and priors, cached where pinning memory is possible."""

    config: Sugar2DDataManagerConfig

    def __init__(self, config: Sugar2DDataManagerConfig, *args, **kwargs) -> None:
        self._priors: Optional[PriorFiles] = None
        self._priors_checked = False
        self._eval_outputs: Optional[DataparserOutputs] = None
        super().__init__(config, *args, **kwargs)
        meta = self.train_dataset.metadata
        meta["dataparser_transform"] = self.train_dataparser_outputs.dataparser_transform.numpy()
        meta["dataparser_scale"] = float(self.train_dataparser_outputs.dataparser_scale)
        meta["camera_centers"] = self.train_dataset.cameras.camera_to_worlds[:, :3, 3].numpy()
        meta["has_masks"] = self.train_dataparser_outputs.mask_filenames is not None
        meta["has_prior_confidence"] = self._priors is not None and self._priors.confidence is not None
        if self._priors is not None:
            self.train_dataset.metadata["prior_views"] = self.prior_views
        elif self.config.load_priors:
            self.train_dataset.metadata["prior_views"] = None  # inference: no images, priors not needed

    # --- priors -------------------------------------------------------------------------------
    def _prior_root(self) -> Path:
        if self.config.priors_dir is not None:
            return self.config.priors_dir
        data = Path(self.config.dataparser.data)
        return (data if data.is_dir() else data.parent) / "priors"

    def _eval_dataparser_outputs(self) -> DataparserOutputs:
        """The eval split's dataparser outputs, parsed once (the prior check and the eval dataset share them)."""
        if self._eval_outputs is None:
            self._eval_outputs = self.dataparser.get_dataparser_outputs(split=self.test_split)
        return self._eval_outputs

    def _scene_priors(self) -> Optional[PriorFiles]:
        """Prior files checked against every image of the scene (train and eval splits together)."""
        if not self.config.load_priors or self.test_mode == "inference":
            return None
        if not self._priors_checked:
            splits = [self.train_dataparser_outputs, self._eval_dataparser_outputs()]
            paths = list(dict.fromkeys(p for o in splits for p in o.image_filenames))
            sizes = [Image.open(p).size for p in paths]
            try:
                self._priors = find_prior_files(self._prior_root(), paths, sizes)
            except ValueError as exc:
                from nerfstudio.utils.rich_utils import CONSOLE

                from sugar2d_method.priors.model_hub import KNOWN_MODELS, model_spec, resolve_model

                spec = model_spec(self.config.prior_model)
                CONSOLE.log(f"no priors in {self._prior_root()} yet: predicting them with {spec}"
                            + (" (downloaded once into the cache if it is not there)" if spec in KNOWN_MODELS else ""))
                try:
                    model = resolve_model(spec)
                except ValueError as why:
                    raise ValueError(f"{exc}; predicting them failed: {why}. Write priors with `sugar2d-priors --data SCENE` "
                                     "(--model NAME|FILE, or --import-depth DIR for your own), or train plain 2DGS without "
                                     f"priors: {PLAIN_2DGS_FLAGS}") from None
                self._generate_priors(model, splits)
                self._priors = find_prior_files(self._prior_root(), paths, sizes)
            self._priors_checked = True
        return self._priors

    def _generate_priors(self, model_path: Path, splits: List[DataparserOutputs]) -> None:
        from rich.progress import track

        from sugar2d_method.priors.generate import generate_priors
        from sugar2d_method.priors.metric3d import Metric3D

        if "points3D_xyz" not in splits[0].metadata:
            raise ValueError("priors: the scale correction needs SfM points; the dataparser loaded none (load_3D_points)")
        seen, paths, index = set(), [], []
        for o in splits:
            for i, p in enumerate(o.image_filenames):
                if p not in seen:
                    seen.add(p)
                    paths.append(p)
                    index.append((o, i))
        cameras = [o.cameras[i : i + 1] for o, i in index]
        Ks = np.array([c.get_intrinsics_matrices()[0].numpy() for c in cameras])
        c2ws = np.array([c.camera_to_worlds[0].numpy() for c in cameras])
        generate_priors(self._prior_root(), Metric3D(model_path), paths, Ks, c2ws,
                        splits[0].metadata["points3D_xyz"].numpy(), float(splits[0].dataparser_scale),
                        progress=lambda it: track(it, description="Metric3D priors"),
                        load=undistorted_loader(paths, cameras))

    def create_train_dataset(self) -> Sugar2DDataset:
        return Sugar2DDataset(self.train_dataparser_outputs, scale_factor=self.config.camera_res_scale_factor,
                              priors=self._scene_priors())

    def create_eval_dataset(self) -> Sugar2DDataset:
        return Sugar2DDataset(self._eval_dataparser_outputs(), scale_factor=self.config.camera_res_scale_factor,
                              priors=self._scene_priors())

    # --- caching ------------------------------------------------------------------------------
    def _load_images(
        self, split: Literal["train", "eval"], cache_images_device: Literal["cpu", "gpu"]
    ) -> List[Dict[str, torch.Tensor]]:
        if cache_images_device == "cpu" and not torch.cuda.is_available():
            cache_images_device = "gpu"  # "gpu" = the datamanager's device, here the CPU: no pin_memory()
        dataset = self.train_dataset if split == "train" else self.eval_dataset
        original = copy.deepcopy(dataset.cameras)
        cached = super()._load_images(split, cache_images_device)
        for idx, data in enumerate(cached):
            if "prior_depth" in data:
                if dataset.priors is not None and dataset.stems[idx] in dataset.priors.undistorted:
                    fit_undistorted_priors(dataset.stems[idx], data)
                else:
                    undistort_priors(original[idx].reshape(()), data)
                for key in [k for k in data if k.startswith("prior_")]:
                    data[key] = data[key].to(self.device)
        return cached

    def training_photos(self) -> List[Tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """Per undistorted training view: (RGB image [H,W,3] float in [0,1], K [3,3], c2w [4,4] in OpenCV
        axes), in nerfstudio's normalised world frame."""
        cameras = self.train_dataset.cameras
        photos = []
        for idx, data in enumerate(self.cached_train):
            c2w = np.eye(4)
            c2w[:3] = cameras.camera_to_worlds[idx].cpu().numpy()
            image = data["image"].cpu().numpy()
            image = image.astype(np.float32) / 255.0 if image.dtype == np.uint8 else image.astype(np.float32)
            photos.append((image[..., :3], cameras[idx].get_intrinsics_matrices().cpu().numpy().astype(np.float64),
                           c2w @ FLIP_YZ))
        return photos

    def prior_views(self) -> List[PriorView]:
        """The undistorted training views with their priors (for the prior-guided initialisation)."""
        views = []
        for data, (image, K, c2w) in zip(self.cached_train, self.training_photos()):
            mask = data["mask"][..., 0].cpu().numpy().astype(bool) if "mask" in data else None
            views.append(PriorView(K=K, c2w=c2w, image=image, depth=data["prior_depth"][..., 0].cpu().numpy(),
                                   normal=data["prior_normal"].cpu().numpy(), mask=mask))
        return views


def undistorted_loader(image_paths: List[Path], cameras: List[Cameras]):
    """`generate.TrainingImageLoader` of the images as nerfstudio trains on them: a camera with
    lens distortion gives its image undistorted by nerfstudio's `_undistort_image` with the
    rewritten intrinsics (frame "undistorted"); a pinhole camera gives the file (frame "file").
    `cameras[i]` is image i's camera (a single `Cameras` element)."""

    def load(i: int):
        camera = cameras[i].reshape(())
        rgb = np.asarray(Image.open(image_paths[i]).convert("RGB"))
        K = camera.get_intrinsics_matrices().numpy()
        if camera.distortion_params is None or torch.all(camera.distortion_params == 0):
            return rgb, K, "file"
        K, rgb, _ = _undistort_image(camera, camera.distortion_params.numpy().copy(), {}, rgb, K)
        return np.ascontiguousarray(rgb), K, "undistorted"

    return load


def fit_undistorted_priors(stem: str, data: Dict[str, torch.Tensor]) -> None:
    """Priors written in the undistorted frame: resize them (nearest) by the image's down-scaling;
    their aspect ratio must be the undistorted image's."""
    h, w = data["image"].shape[:2]
    ph, pw = data["prior_depth"].shape[:2]
    if (ph, pw) == (h, w):
        return
    if abs(ph * w - pw * h) > max(h, w):
        raise ValueError(f"priors/{stem}.npy: {ph}x{pw} (undistorted frame), but the undistorted image is {h}x{w}")
    for key in [k for k in data if k.startswith("prior_")]:
        arr = data[key].numpy()
        arr = cv2.resize(arr, (w, h), interpolation=cv2.INTER_NEAREST).reshape(h, w, -1)
        data[key] = torch.from_numpy(np.ascontiguousarray(arr))


def undistort_priors(camera: Cameras, data: Dict[str, torch.Tensor]) -> None:
    """Undistort `prior_depth`/`prior_normal` (and `prior_confidence`) of `data` in place exactly as
    nerfstudio undistorted its image (same function and camera); depth and confidence are kept only
    where no invalid pixel was blended in."""
    if camera.distortion_params is None or torch.all(camera.distortion_params == 0):
        return
    dist = camera.distortion_params.numpy()
    depth = data["prior_depth"].numpy()[..., 0]
    valid = (depth > 0).astype(np.float32)
    confidence = data["prior_confidence"].numpy()[..., 0] if "prior_confidence" in data else np.zeros_like(depth)
    stacked = np.stack([depth, valid, confidence], axis=-1)
    _, stacked, _ = _undistort_image(camera, dist.copy(), {}, stacked, camera.get_intrinsics_matrices().numpy())
    _, normal, _ = _undistort_image(camera, dist.copy(), {}, data["prior_normal"].numpy(),
                                    camera.get_intrinsics_matrices().numpy())
    depth = np.where(stacked[..., 1] > 0.999, stacked[..., 0], 0.0).astype(np.float32)
    norm = np.linalg.norm(normal, axis=-1, keepdims=True)
    normal = np.where(norm > 0.5, normal / np.maximum(norm, 1e-12), 0.0).astype(np.float32)
    if depth.shape != data["image"].shape[:2]:
        raise ValueError(f"priors: undistorted prior is {depth.shape}, image is {tuple(data['image'].shape[:2])}")
    data["prior_depth"] = torch.from_numpy(depth[..., None])
    data["prior_normal"] = torch.from_numpy(np.ascontiguousarray(normal))
    if "prior_confidence" in data:
        data["prior_confidence"] = torch.from_numpy(np.where(stacked[..., 1:2] > 0.999, stacked[..., 2:3], 0.0).astype(np.float32))
