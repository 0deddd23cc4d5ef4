"""Metric3D depth, normals and normal confidence from an ONNX file with onnxruntime (paper §2.1).

The signature is read from the file (names, ranks, fixed or symbolic sizes, dtypes, metadata), so
every Metric3D export in use loads:
  - onnx-community (`onnx-community/metric3d-vit-*`): input `pixel_values` [batch,3,height,width],
    dynamic, raw RGB 0..255; outputs `predicted_depth` [B,H',W'], `predicted_normal` [B,3,H',W'],
    `normal_confidence` [B,H',W'] with H' = 4·⌊3.5·⌊H/14⌋⌋ (H' = H only for multiples of 28). Fed
    `DYNAMIC_INPUT_SIZE` (the ViT input size) unless told otherwise; a size must be a multiple of 28.
  - the official export script: input `image` [1,3,616,1064] (or 544×1216), output `pred_depth`
    [1,1,H,W] only; fixed size, fed as it is.
  - exports that normalise outside the graph: model metadata `Normalization` (mean and std, on the
    0..1 scale if every mean is ≤ 1, else on 0..255) is applied before feeding; a numeric
    `PredictionFactor` multiplies the depth (a constant factor, which the per-image SfM scale absorbs
    anyway); anything else there is refused by name.
Aliases: input `image`/`pixel_values`; depth `pred_depth`/`predicted_depth`/`depth`; normal
`pred_normal`/`predicted_normal`/`normal` (a 4th channel is the confidence κ); `normal_confidence`.
float16 inputs and outputs are cast. Weights in external-data files beside the model are found by
reading the model's initializers (`external_files`) and hashed with it.

Pre-processing as Metric3D's: aspect-preserving resize to fit the input, padding with the ImageNet
mean colour, centred; an output of another size than the input (H' ≠ H) is resized to the input
first, then un-padded exactly and resized back to the image. Metric depth is for Metric3D's
canonical camera (focal 1000 px): depth = pred × f / 1000 with f the focal length of the *resized*
image. Normals are in the OpenCV camera frame; without a normal output the caller derives them from
the depth (`has_normals` says which).
"""

from __future__ import annotations

import hashlib
import json
import mmap
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, Iterator, List, Optional, Tuple

import cv2
import numpy as np

CANONICAL_FOCAL = 1000.0  # Metric3D's canonical camera focal length (px)
PAD_RGB = (123.675, 116.28, 103.53)  # ImageNet mean in 0..255, Metric3D's padding value
DYNAMIC_INPUT_SIZE = (616, 1064)  # Metric3D's ViT input size (H, W), fed to dynamic-shape exports
DYNAMIC_MULTIPLE = 28  # the ViT exports return H' = H only when H is a multiple of 28

INPUT_NAMES = ("image", "pixel_values")
DEPTH_NAMES = ("pred_depth", "predicted_depth", "depth")
NORMAL_NAMES = ("pred_normal", "predicted_normal", "normal")
CONFIDENCE_NAMES = ("normal_confidence",)
SUPPORTED = ("supported: one input 'image' or 'pixel_values' [B,3,H,W] (float32/float16, fixed or dynamic H,W) "
             "and outputs 'pred_depth'/'predicted_depth'/'depth' [B,H,W] or [B,1,H,W], optionally "
             "'pred_normal'/'predicted_normal'/'normal' [B,3|4,H,W] and 'normal_confidence' [B,H,W]")


@dataclass
class Prediction:
    depth: np.ndarray  # [H,W] z-depth before the SfM alignment (for Metric3D: metric); 0 = none
    normal: Optional[np.ndarray] = None  # [H,W,3] normals, OpenCV camera frame; None = derive from depth
    confidence: Optional[np.ndarray] = None  # [H,W] normal confidence κ (higher = surer); None = none


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


# --- external data: the ONNX protobuf read just far enough to find tensor locations -------------------
def _varint(buf, i: int) -> Tuple[int, int]:
    shift = value = 0
    while True:
        b = buf[i]
        i += 1
        value |= (b & 0x7F) << shift
        if b < 0x80:
            return value, i
        shift += 7


def _fields(buf, start: int, end: int) -> Iterator[Tuple[int, int, int]]:
    """(field number, start, end) of each length-delimited field of the message in buf[start:end]."""
    i = start
    while i < end:
        key, i = _varint(buf, i)
        wire = key & 7
        if wire == 0:
            _, i = _varint(buf, i)
        elif wire == 1:
            i += 8
        elif wire == 5:
            i += 4
        elif wire == 2:
            n, i = _varint(buf, i)
            yield key >> 3, i, i + n
            i += n
        else:
            raise ValueError(f"unexpected protobuf wire type {wire}")


def _tensor_locations(buf, start: int, end: int) -> Iterator[str]:
    for f, s, e in _fields(buf, start, end):
        if f == 13:  # TensorProto.external_data: StringStringEntryProto {key = 1, value = 2}
            entry = {k: bytes(buf[a:b]).decode() for k, a, b in _fields(buf, s, e) if k in (1, 2)}
            if entry.get(1) == "location" and 2 in entry:
                yield entry[2]


def _graph_locations(buf, start: int, end: int) -> Iterator[str]:
    for f, s, e in _fields(buf, start, end):
        if f == 5:  # GraphProto.initializer
            yield from _tensor_locations(buf, s, e)
        elif f == 1:  # GraphProto.node -> NodeProto.attribute (5) -> t (5), g (6), tensors (10), graphs (11)
            for fa, sa, ea in _fields(buf, s, e):
                if fa != 5:
                    continue
                for fv, sv, ev in _fields(buf, sa, ea):
                    if fv in (5, 10):
                        yield from _tensor_locations(buf, sv, ev)
                    elif fv in (6, 11):
                        yield from _graph_locations(buf, sv, ev)


def external_files(path: Path) -> List[Path]:
    """The external-data files an ONNX model's tensors are stored in (paths beside the model)."""
    with open(path, "rb") as f:
        if f.seek(0, 2) == 0:
            return []
        with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as buf:
            try:
                names = {loc for fg, s, e in _fields(buf, 0, len(buf)) if fg == 7 for loc in _graph_locations(buf, s, e)}
            except (IndexError, ValueError, UnicodeDecodeError):
                return []  # not a protobuf we can read; onnxruntime reports what is wrong with it
    return [path.parent / n for n in sorted(names)]


# --- pre- and post-processing --------------------------------------------------------------------------
def fit_and_pad(image: np.ndarray, size: Tuple[int, int]) -> Tuple[np.ndarray, float, Tuple[int, int, int, int]]:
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


def _resize(arr: np.ndarray, shape: Tuple[int, int]) -> np.ndarray:
    if arr.shape[:2] == tuple(shape):
        return arr.astype(np.float32)
    out = cv2.resize(arr.astype(np.float32), (shape[1], shape[0]), interpolation=cv2.INTER_LINEAR)
    return out.reshape(shape[0], shape[1], *arr.shape[2:])


def unpad_and_resize(pred: np.ndarray, pad: Tuple[int, int, int, int], shape: Tuple[int, int],
                     fed: Optional[Tuple[int, int]] = None) -> np.ndarray:
    """Inverse of `fit_and_pad` for a prediction [H',W'] or [H',W',C]: resized to the size it was
    fed (`fed`, default its own size) first, then un-padded and resized to `shape`."""
    pred = _resize(pred, fed) if fed is not None else pred
    top, bottom, left, right = pad
    hin, win = pred.shape[:2]
    return _resize(pred[top : hin - bottom, left : win - right], shape)


def facing_unit_normals(normal: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Unit normals [H,W,3] flipped to face the camera (n · ray < 0); zero stays zero."""
    h, w = normal.shape[:2]
    xs, ys = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    rays = np.stack([(xs - K[0, 2]) / K[0, 0], (ys - K[1, 2]) / K[1, 1], np.ones_like(xs)], axis=-1)
    normal = np.where(np.isfinite(normal), normal, 0.0)
    norm = np.linalg.norm(normal, axis=-1, keepdims=True)
    n = np.where(norm > 1e-6, normal / np.maximum(norm, 1e-12), 0.0)
    n = np.where(((n * rays).sum(-1, keepdims=True) > 0), -n, n)
    return n.astype(np.float32)


# --- the model -----------------------------------------------------------------------------------------
def _channels(shape, allowed: Tuple[int, ...]) -> bool:
    """A rank-4 [B,C,H,W] shape whose C is one of `allowed` (or symbolic)."""
    return len(shape) == 4 and (shape[1] in allowed or not isinstance(shape[1], int))


def _pick(outputs, names: Tuple[str, ...]):
    return next((o for o in outputs if o.name in names), None)


def _numbers(text: str) -> List[float]:
    return [float(x) for x in re.findall(r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?", text)]


def parse_normalization(text: str, path: Path) -> Tuple[np.ndarray, np.ndarray]:
    """Model metadata `Normalization` as (mean, std) on the 0..255 scale: JSON {"mean": [3],
    "std": [3]} or six numbers (mean then std); values ≤ 1 are taken as the 0..1 scale."""
    try:
        data = json.loads(text)
    except json.JSONDecodeError:
        data = None
    if isinstance(data, dict) and "mean" in data and "std" in data:
        values = [float(v) for v in list(data["mean"]) + list(data["std"])]
    else:
        values = _numbers(text)
    if len(values) != 6 or any(v <= 0 for v in values[3:]):
        raise ValueError(f"{path}: model metadata Normalization {text!r} is not a mean and std of 3 channels each")
    mean, std = np.array(values[:3], np.float32), np.array(values[3:], np.float32)
    if mean.max() <= 1.0:
        mean, std = mean * 255.0, std * 255.0
    return mean, std


def parse_prediction_factor(text: str, path: Path) -> float:
    """Model metadata `PredictionFactor`: a positive number multiplying the depth; else refused."""
    try:
        factor = float(text.strip())
    except ValueError:
        factor = float("nan")
    if not (np.isfinite(factor) and factor > 0):
        raise ValueError(f"{path}: unknown model metadata PredictionFactor {text!r}; supported: a positive number "
                         "multiplying the predicted depth")
    return factor


class Metric3D:
    """An onnxruntime session of a Metric3D export (CUDA execution provider when available).
    `input_size` overrides the size fed to a dynamic-shape export (must be a multiple of 28)."""

    depth_kind = "metric"

    def __init__(self, path: Path, input_size: Optional[Tuple[int, int]] = None) -> None:
        import onnxruntime as ort

        path = Path(path)
        if not path.is_file():
            raise ValueError(f"{path}: Metric3D ONNX file not found (see README: monocular priors)")
        self.path = path
        self.files = [path] + external_files(path)
        missing = [p.name for p in self.files[1:] if not p.is_file()]
        if missing:
            raise ValueError(f"{path}: its weights are in external-data file(s) {', '.join(missing)}, not found "
                             f"beside it in {path.parent} (download them with the model)")
        self._ort = ort
        self.session = self._open(ort.GraphOptimizationLevel.ORT_ENABLE_ALL)
        inputs, outputs = self.session.get_inputs(), self.session.get_outputs()
        found = (f"inputs {[(i.name, i.shape, i.type) for i in inputs]}, "
                 f"outputs {[(o.name, o.shape, o.type) for o in outputs]}")
        inp = inputs[0] if len(inputs) == 1 else None
        depth, normal, conf = _pick(outputs, DEPTH_NAMES), _pick(outputs, NORMAL_NAMES), _pick(outputs, CONFIDENCE_NAMES)
        ok = (inp is not None and inp.name in INPUT_NAMES and _channels(inp.shape, (3,))
              and inp.type in ("tensor(float)", "tensor(float16)") and depth is not None and len(depth.shape) in (3, 4)
              and (normal is None or _channels(normal.shape, (3, 4))) and (conf is None or len(conf.shape) in (3, 4)))
        if not ok:
            raise ValueError(f"{path}: unsupported ONNX signature: {found}; {SUPPORTED}")
        self.input_name = inp.name
        self.input_dtype = np.float16 if inp.type == "tensor(float16)" else np.float32
        dims = inp.shape[2:]
        self.dynamic = not all(isinstance(d, int) for d in dims)
        if not self.dynamic:
            fixed = (int(dims[0]), int(dims[1]))
            if input_size is not None and tuple(input_size) != fixed:
                raise ValueError(f"{path}: input size {tuple(input_size)} requested, but the model's input is fixed at {fixed}")
            self.input_size = fixed
        else:
            self.input_size = tuple(int(v) for v in (input_size or DYNAMIC_INPUT_SIZE))
            if len(self.input_size) != 2 or any(v <= 0 or v % DYNAMIC_MULTIPLE for v in self.input_size):
                raise ValueError(f"{path}: input size {self.input_size} for a dynamic-shape export must be two positive "
                                 f"multiples of {DYNAMIC_MULTIPLE} (H, W), e.g. {DYNAMIC_INPUT_SIZE}")
        meta = self.session.get_modelmeta().custom_metadata_map
        self.normalization = parse_normalization(meta["Normalization"], path) if "Normalization" in meta else None
        self.depth_factor = parse_prediction_factor(meta["PredictionFactor"], path) if "PredictionFactor" in meta else 1.0
        self.output_names = [depth.name] + ([normal.name] if normal is not None else []) + ([conf.name] if conf is not None else [])
        self.has_normals = normal is not None
        self.has_confidence = conf is not None or (normal is not None and normal.shape[1] == 4)
        self.signature = {"input": [inp.name, list(inp.shape), inp.type],
                          "outputs": [[o.name, list(o.shape), o.type] for o in outputs if o.name in self.output_names]}
        self._optimized = True

    def _open(self, level):
        ort = self._ort
        providers = [p for p in ("CUDAExecutionProvider", "CPUExecutionProvider") if p in ort.get_available_providers()]
        options = ort.SessionOptions()
        options.graph_optimization_level = level
        try:
            return ort.InferenceSession(str(self.path), sess_options=options, providers=providers)
        except Exception as exc:  # onnxruntime raises its own exception types
            if level != ort.GraphOptimizationLevel.ORT_DISABLE_ALL:
                # some fp16 graphs load on the CPU only without graph optimisations
                try:
                    return self._open(ort.GraphOptimizationLevel.ORT_DISABLE_ALL)
                except ValueError:
                    pass
            raise ValueError(f"{self.path}: not a loadable ONNX model ({type(exc).__name__}: "
                             f"{str(exc).splitlines()[0][:200] if str(exc) else ''})") from exc

    @property
    def provider(self) -> str:
        return self.session.get_providers()[0]

    def identity(self) -> Dict:
        """What the priors depend on: a change of any of it redoes them."""
        hashes = {p.name: file_sha256(p) for p in self.files}
        return {"source": "metric3d", "model": str(self.path), "model_sha256": hashes[self.path.name],
                "model_files": hashes, "input_size": list(self.input_size)}

    def describe(self) -> Dict:
        return {"provider": self.provider, "signature": self.signature,
                "normals": "predicted" if self.has_normals else "from depth",
                "confidence": "predicted" if self.has_confidence else "none"}

    def _run(self, feed: np.ndarray) -> List[np.ndarray]:
        try:
            return self.session.run(self.output_names, {self.input_name: feed})
        except Exception:
            if not self._optimized:
                raise
            # a graph optimisation that breaks at run time (seen with fp16 exports on the CPU): once more without
            self.session, self._optimized = self._open(self._ort.GraphOptimizationLevel.ORT_DISABLE_ALL), False
            return self.session.run(self.output_names, {self.input_name: feed})

    def predict(self, stem: str, image: np.ndarray, K: np.ndarray) -> Prediction:
        """Depth, normals and confidence of an RGB image [H,W,3] (uint8 or 0..255 float) with intrinsics K."""
        h, w = image.shape[:2]
        padded, s, pad = fit_and_pad(np.asarray(image, dtype=np.float32)[..., :3], self.input_size)
        if self.normalization is not None:
            padded = (padded - self.normalization[0]) / self.normalization[1]
        outs = [np.asarray(o, dtype=np.float32) for o in self._run(padded.transpose(2, 0, 1)[None].astype(self.input_dtype))]
        depth_out = outs[0].reshape(outs[0].shape[-2:])
        depth = unpad_and_resize(depth_out, pad, (h, w), self.input_size)
        depth = depth * float(K[0, 0] * s / CANONICAL_FOCAL) * self.depth_factor
        depth = np.where(np.isfinite(depth) & (depth > 0), depth, 0.0).astype(np.float32)
        normal = confidence = None
        if self.has_normals:
            n = outs[1][0].transpose(1, 2, 0)
            n = unpad_and_resize(n, pad, (h, w), self.input_size)
            normal = n[..., :3]
            if n.shape[-1] == 4:
                confidence = n[..., 3]
        if len(outs) > (2 if self.has_normals else 1):
            c = outs[-1].reshape(outs[-1].shape[-2:])
            confidence = unpad_and_resize(c, pad, (h, w), self.input_size)
        if confidence is not None:
            confidence = np.where(np.isfinite(confidence) & (confidence > 0), confidence, 0.0).astype(np.float32)
        return Prediction(depth, normal, confidence)
