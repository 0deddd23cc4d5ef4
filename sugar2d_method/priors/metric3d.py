"""Metric3D depth (and normals) from an ONNX file with onnxruntime (paper §2.1).

Supported signatures (checked when the file is opened; anything else is refused by name):
  depth only (the official export): input `image` [1,3,H_in,W_in] float RGB in 0..255 (the model
      normalises inside), output `pred_depth` [1,1,H_in,W_in] or [1,H_in,W_in];
  depth + normals: the same input, outputs `pred_depth` and `pred_normal` [1,3,H_in,W_in] (extra
      outputs such as a normal confidence are ignored).
Pre-processing as Metric3D's: aspect-preserving resize so the image fits H_in × W_in, padding with the
ImageNet mean colour, centred; the prediction is un-padded exactly and resized back to the image.
Metric depth is predicted for Metric3D's canonical camera (focal 1000 px): depth = pred × f / 1000
with f the focal length of the *resized* image. Normals are taken in the OpenCV camera frame and
flipped to face the camera; without a normal output they are derived from the depth (2DGS's
`depth_to_normal`), and `has_normals` says so.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from rasterizer_cuda import normal_from_depth

CANONICAL_FOCAL = 1000.0  # Metric3D's canonical camera focal length (px)
PAD_RGB = (123.675, 116.28, 103.53)  # ImageNet mean in 0..255, Metric3D's padding value


@dataclass
class Prediction:
    depth: np.ndarray  # [H,W] metric z-depth (before the SfM scale correction)
    normal: np.ndarray  # [H,W,3] unit normals, OpenCV camera frame, facing the camera


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def fit_and_pad(image: np.ndarray, size: tuple[int, int]) -> tuple[np.ndarray, float, tuple[int, int, int, int]]:
    """Resize [H,W,3] RGB (0..255) to fit `size` = (H_in, W_in) keeping the aspect, pad centred.
    Returns the padded image, the resize factor and the (top, bottom, left, right) padding."""
    h, w = image.shape[:2]
    hin, win = size
    s = min(hin / h, win / w)
    nh, nw = max(1, int(round(h * s))), max(1, int(round(w * s)))
    resized = cv2.resize(image.astype(np.float32), (nw, nh), interpolation=cv2.INTER_LINEAR)
    top, left = (hin - nh) // 2, (win - nw) // 2
    pad = (top, hin - nh - top, left, win - nw - left)
    out = np.empty((hin, win, 3), np.float32)
    out[:] = PAD_RGB
    out[top : top + nh, left : left + nw] = resized
    return out, s, pad


def unpad_and_resize(pred: np.ndarray, pad: tuple[int, int, int, int], shape: tuple[int, int]) -> np.ndarray:
    """Inverse of `fit_and_pad` for a prediction [H_in,W_in] or [H_in,W_in,C]."""
    top, bottom, left, right = pad
    hin, win = pred.shape[:2]
    crop = pred[top : hin - bottom, left : win - right]
    out = cv2.resize(crop.astype(np.float32), (shape[1], shape[0]), interpolation=cv2.INTER_LINEAR)
    return out.reshape(shape[0], shape[1], *pred.shape[2:])


class Metric3D:
    """An onnxruntime session of a Metric3D export (CUDA execution provider when available)."""

    def __init__(self, path: Path) -> None:
        import onnxruntime as ort

        path = Path(path)
        if not path.is_file():
            raise ValueError(f"{path}: Metric3D ONNX file not found (see README: monocular priors)")
        providers = [p for p in ("CUDAExecutionProvider", "CPUExecutionProvider") if p in ort.get_available_providers()]
        try:
            self.session = ort.InferenceSession(str(path), providers=providers)
        except Exception as exc:  # onnxruntime raises its own exception types for corrupt files
            raise ValueError(f"{path}: not a loadable ONNX model ({type(exc).__name__}: {str(exc).splitlines()[0][:200]})") from exc
        self.path = path
        inputs, outputs = self.session.get_inputs(), self.session.get_outputs()
        found = (f"inputs {[(i.name, i.shape) for i in inputs]}, outputs {[(o.name, o.shape) for o in outputs]}")
        names = [o.name for o in outputs]
        shape = inputs[0].shape if len(inputs) == 1 else None
        if (len(inputs) != 1 or inputs[0].name != "image" or len(shape) != 4 or shape[1] != 3
                or not all(isinstance(d, int) for d in shape[2:]) or "pred_depth" not in names):
            raise ValueError(f"{path}: unsupported ONNX signature: {found}; supported: input 'image' [1,3,H,W] "
                             "(fixed H,W) with output 'pred_depth' (and optionally 'pred_normal')")
        self.input_size = (int(shape[2]), int(shape[3]))
        self.has_normals = "pred_normal" in names
        self.output_names = ["pred_depth"] + (["pred_normal"] if self.has_normals else [])
        self.provider = self.session.get_providers()[0]

    def predict(self, image: np.ndarray, K: np.ndarray) -> Prediction:
        """Depth and normals of an RGB image [H,W,3] (uint8 or 0..255 float) with intrinsics K."""
        h, w = image.shape[:2]
        padded, s, pad = fit_and_pad(np.asarray(image, dtype=np.float32)[..., :3], self.input_size)
        outs = self.session.run(self.output_names, {"image": padded.transpose(2, 0, 1)[None]})
        depth_in = np.asarray(outs[0], dtype=np.float32).reshape(self.input_size)
        depth = unpad_and_resize(depth_in, pad, (h, w)) * float(K[0, 0] * s / CANONICAL_FOCAL)
        depth = np.where(np.isfinite(depth) & (depth > 0), depth, 0.0).astype(np.float32)
        if self.has_normals:
            n = np.asarray(outs[1], dtype=np.float32).reshape(3, *self.input_size).transpose(1, 2, 0)
            normal = unpad_and_resize(n, pad, (h, w))
        else:
            d = torch.from_numpy(depth)[..., None]
            normal = normal_from_depth(d, torch.eye(4), torch.as_tensor(K, dtype=torch.float32)).numpy()
        return Prediction(depth, facing_unit_normals(normal, K))


def facing_unit_normals(normal: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Unit normals [H,W,3] flipped to face the camera (n · ray < 0); zero stays zero."""
    h, w = normal.shape[:2]
    xs, ys = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    rays = np.stack([(xs - K[0, 2]) / K[0, 0], (ys - K[1, 2]) / K[1, 1], np.ones_like(xs)], axis=-1)
    norm = np.linalg.norm(normal, axis=-1, keepdims=True)
    n = np.where(norm > 1e-6, normal / np.maximum(norm, 1e-12), 0.0)
    n = np.where(((n * rays).sum(-1, keepdims=True) > 0), -n, n)
    return n.astype(np.float32)

