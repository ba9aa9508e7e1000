#!/usr/bin/env python3
"""Writes the tiny ONNX models the perception tests load (models/test/*.onnx).

    python models/make_test_models.py

Each takes `images` float32 [1, 3, 64, 64] and returns a constant tensor plus
0 x mean(images), so ONNX Runtime really runs a graph over the input:
- v5_const.onnx: YOLOv5 layout [1, 4, 7] (nc = 2, names {0: 'cat', 1: 'lego_brick'}),
- v8_const.onnx: YOLOv8 layout [1, 6, 4] (nc = 2, same names, imgsz [64, 64]),
- bad_layout.onnx: [1, 3, 8, 8], which is neither layout,
- dynamic_input.onnx: v5 with a dynamic input size and no imgsz metadata,
- dynamic_output.onnx: v8 with every axis symbolic, input [batch, 3, height, width] and
  output [batch, dim_1, anchors], as `yolo export format=onnx dynamic=True` declares them,
  and the imgsz metadata (the detector must resolve the output by a first inference).
"""

import numpy as np
import onnx
from onnx import TensorProto, helper

OUT = "models/test"


def model(name, const, meta, inp_shape=(1, 3, 64, 64), out_shape=None):
    """Writes OUT/name.onnx: `const` + 0 x mean(images), with these metadata and shapes
    (dimensions may be symbolic names; the output's default is the constant's shape)."""
    inp = helper.make_tensor_value_info("images", TensorProto.FLOAT, list(inp_shape))
    out = helper.make_tensor_value_info(
        "output0", TensorProto.FLOAT, list(const.shape if out_shape is None else out_shape)
    )
    nodes = [
        helper.make_node("ReduceMean", ["images"], ["m"], keepdims=0),
        helper.make_node("Mul", ["m", "zero"], ["z"]),
        helper.make_node("Add", ["table", "z"], ["output0"]),
    ]
    inits = [
        helper.make_tensor("zero", TensorProto.FLOAT, [], [0.0]),
        helper.make_tensor("table", TensorProto.FLOAT, const.shape, const.flatten().tolist()),
    ]
    g = helper.make_graph(nodes, name, [inp], [out], inits)
    m = helper.make_model(g, opset_imports=[helper.make_opsetid("", 17)], producer_name="aod-tests")
    m.ir_version = 8
    for k, v in meta.items():
        p = m.metadata_props.add()
        p.key, p.value = k, v
    onnx.checker.check_model(m)
    onnx.save(m, f"{OUT}/{name}.onnx")


names = "{0: 'cat', 1: 'lego_brick'}"
# YOLOv5 rows: cx, cy, w, h, obj, cls0, cls1 (input pixels of 64x64).
v5 = np.array([[
    [32, 32, 16, 8, 0.9, 0.1, 0.8],   # lego_brick 0.72
    [33, 32, 16, 8, 0.8, 0.1, 0.7],   # suppressed by NMS
    [10, 10, 6, 6, 0.9, 0.9, 0.05],   # a cat
    [50, 50, 6, 6, 0.2, 0.1, 0.9],    # obj below threshold
]], dtype=np.float32)
model("v5_const", v5, {"names": names, "stride": "32", "imgsz": "[64, 64]"})
# YOLOv8: [1, 4 + nc, N].
v8 = np.array([[
    [32, 10, 50, 20],
    [32, 10, 50, 40],
    [16, 6, 6, 4],
    [8, 6, 6, 4],
    [0.1, 0.9, 0.1, 0.0],
    [0.6, 0.05, 0.2, 0.3],
]], dtype=np.float32)
model("v8_const", v8, {"names": names, "stride": "32", "imgsz": "[64, 64]"})
model("bad_layout", np.zeros((1, 3, 8, 8), np.float32), {"names": names})


# v5 with a dynamic input size and no imgsz metadata.
model("dynamic_input", v5, {"names": names}, inp_shape=(1, 3, "h", "w"), out_shape=(1, 4, 7))
# v8 with every axis symbolic, as `yolo export format=onnx dynamic=True` declares them.
model(
    "dynamic_output",
    v8,
    {"names": names, "stride": "32", "imgsz": "[64, 64]"},
    inp_shape=("batch", 3, "height", "width"),
    out_shape=("batch", "Concatoutput0_dim_1", "anchors"),
)
print("wrote", OUT)
