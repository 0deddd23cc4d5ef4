"""Small ONNX models with the real Metric3D export signatures whose outputs encode their input.

Each model resizes its (de-normalised, 0..255) input to its output size H' × W' and predicts
  depth  = mean colour,                       normal = (R - 128, G - 128, -200),
  confidence κ = B / 255 + 0.01,
so a written prior tells, pixel by pixel, which colour the network saw there (`expected`).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional, Sequence, Tuple

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

OPSET = 17
NORMAL_W = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 0]], np.float32)
NORMAL_B = np.array([-128, -128, -200], np.float32)
CONF_W = np.array([[0, 0, 1 / 255]], np.float32)
CONF_B = np.array([0.01], np.float32)


def expected(rgb: np.ndarray) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(grey, unit normal facing -z, κ) of an RGB image [H,W,3] in 0..255."""
    rgb = rgb.astype(np.float64)
    n = rgb @ NORMAL_W.T + NORMAL_B
    return rgb.mean(-1), n / np.linalg.norm(n, axis=-1, keepdims=True), rgb[..., 2] / 255 + 0.01


def build(path: Path, *, input_name: str = "pixel_values", dynamic: bool = True, size: Tuple[int, int] = (32, 48),
          depth_name: str = "predicted_depth", depth_rank: int = 3, normal_name: Optional[str] = "predicted_normal",
          normal_channels: int = 3, confidence_name: Optional[str] = "normal_confidence",
          out_formula: Sequence[int] = (14, 7, 2, 4), fp16: bool = False, external_data: Optional[str] = None,
          normalization: Optional[dict] = None, metadata: Optional[dict] = None) -> Path:
    """Write the model: H' = ((H // a) * b // c) * d for `out_formula` (a, b, c, d) — Metric3D's
    ViT decoder is (14, 7, 2, 4), i.e. 4·⌊3.5·⌊H/14⌋⌋; (1, 1, 1, 1) keeps the size."""
    a, b, c, d = out_formula
    elem = TensorProto.FLOAT16 if fp16 else TensorProto.FLOAT
    dims = ["batch_size", 3, "height", "width"] if dynamic else [1, 3, *size]
    inits = []  # float weights (external data when asked); the shape arithmetic stays inline as constants
    nodes = [helper.make_node("Cast", ["x_in"], ["x0"], to=TensorProto.FLOAT)]
    nodes += [helper.make_node("Constant", [], [n], value=numpy_helper.from_array(np.array(v, np.int64), n))
              for n, v in (("a", a), ("b", b), ("c", c), ("d", d), ("i0", [0]), ("i2", [2]), ("i4", [4]))]
    x = "x0"
    if normalization is not None:  # the model expects (x - mean) / std: undo it inside
        mean = np.array(normalization["mean"], np.float32).reshape(1, 3, 1, 1)
        std = np.array(normalization["std"], np.float32).reshape(1, 3, 1, 1)
        if mean.max() <= 1:
            mean, std = mean * 255, std * 255
        inits += [numpy_helper.from_array(std, "std"), numpy_helper.from_array(mean, "mean")]
        nodes += [helper.make_node("Mul", [x, "std"], ["xs"]), helper.make_node("Add", ["xs", "mean"], ["xd"])]
        x = "xd"
    nodes += [
        helper.make_node("Shape", [x], ["shape"]),
        helper.make_node("Slice", ["shape", "i0", "i2"], ["bc"]),
        helper.make_node("Slice", ["shape", "i2", "i4"], ["hw"]),
        helper.make_node("Div", ["hw", "a"], ["h1"]), helper.make_node("Mul", ["h1", "b"], ["h2"]),
        helper.make_node("Div", ["h2", "c"], ["h3"]), helper.make_node("Mul", ["h3", "d"], ["hw2"]),
        helper.make_node("Concat", ["bc", "hw2"], ["sizes"], axis=0),
        helper.make_node("Resize", [x, "", "", "sizes"], ["r"], mode="linear"),
        helper.make_node("ReduceMean", ["r"], ["depth32"], axes=[1], keepdims=1 if depth_rank == 4 else 0),
    ]
    outs = [("depth32", depth_name, ["batch_size", "h", "w"] if depth_rank == 3 else ["batch_size", 1, "h", "w"])]
    if normal_name is not None:
        w, bias = NORMAL_W, NORMAL_B
        if normal_channels == 4:
            w, bias = np.concatenate([NORMAL_W, CONF_W]), np.concatenate([NORMAL_B, CONF_B])
        inits += [numpy_helper.from_array(w.reshape(len(w), 3, 1, 1), "nw"), numpy_helper.from_array(bias, "nb")]
        nodes.append(helper.make_node("Conv", ["r", "nw", "nb"], ["normal32"]))
        outs.append(("normal32", normal_name, ["batch_size", normal_channels, "h", "w"]))
    if confidence_name is not None:
        inits += [numpy_helper.from_array(CONF_W.reshape(1, 3, 1, 1), "cw"), numpy_helper.from_array(CONF_B, "cb")]
        nodes += [helper.make_node("Conv", ["r", "cw", "cb"], ["conf4"]),
                  helper.make_node("ReduceMean", ["conf4"], ["conf32"], axes=[1], keepdims=0)]
        outs.append(("conf32", confidence_name, ["batch_size", "h", "w"]))
    fixed = {"batch_size": 1, "h": ((size[0] // a) * b // c) * d, "w": ((size[1] // a) * b // c) * d}
    outputs = []
    for internal, name, shape in outs:
        nodes.append(helper.make_node("Cast", [internal], [name], to=elem))
        outputs.append(helper.make_tensor_value_info(name, elem, shape if dynamic else [fixed.get(s, s) for s in shape]))
    nodes[0].input[0] = input_name
    graph = helper.make_graph(nodes, "metric3d_fixture", [helper.make_tensor_value_info(input_name, elem, dims)],
                              outputs, initializer=inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)])
    model.ir_version = 8
    meta = dict(metadata or {})
    if normalization is not None:
        meta["Normalization"] = json.dumps(normalization)
    for k, v in meta.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = k, v
    onnx.checker.check_model(model)
    if external_data:
        onnx.save_model(model, str(path), save_as_external_data=True, all_tensors_to_one_file=True,
                        location=external_data, size_threshold=0)
    else:
        onnx.save_model(model, str(path))
    return path


def official(path: Path, size: Tuple[int, int] = (32, 48), **kw) -> Path:
    """The official export script's signature: `image` [1,3,H,W] fixed -> `pred_depth` [1,1,H,W] only."""
    return build(path, input_name="image", dynamic=False, size=size, depth_name="pred_depth", depth_rank=4,
                 normal_name=None, confidence_name=None, out_formula=(1, 1, 1, 1), **kw)
