import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper, numpy_helper
from sonar_proposals.export.errors import ExportError
from sonar_proposals.export.macs import count_macs


def _tiny(path):
    """frame (1,1,H,W) -> Conv 3x3 (4 out, no pad) -> Conv 1x1 grouped (2 groups, 4 out) -> Relu ->
    Flatten -> MatMul (K, 5) -> Gemm (5, 3)."""
    w1 = numpy_helper.from_array(np.ones((4, 1, 3, 3), np.float32), "w1")
    w2 = numpy_helper.from_array(np.ones((4, 2, 1, 1), np.float32), "w2")
    m = numpy_helper.from_array(np.ones((4 * 6 * 8, 5), np.float32), "m")
    g = numpy_helper.from_array(np.ones((5, 3), np.float32), "g")
    nodes = [
        helper.make_node("Conv", ["frame", "w1"], ["c1"], kernel_shape=[3, 3]),
        helper.make_node("Conv", ["c1", "w2"], ["c2"], group=2),
        helper.make_node("Relu", ["c2"], ["r"]),
        helper.make_node("Flatten", ["r"], ["f"]),
        helper.make_node("MatMul", ["f", "m"], ["mm"]),
        helper.make_node("Gemm", ["mm", "g"], ["out"]),
    ]
    graph = helper.make_graph(
        nodes,
        "tiny",
        [helper.make_tensor_value_info("frame", TensorProto.FLOAT, [1, 1, "h", "w"])],
        [helper.make_tensor_value_info("out", TensorProto.FLOAT, None)],
        [w1, w2, m, g],
    )
    onnx.save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)]), str(path))


def test_tiny_graph_hand_counted(tmp_path):
    p = tmp_path / "tiny.onnx"
    _tiny(p)
    macs = count_macs(p, 8, 10)
    # conv1: output 4 x 6 x 8 = 192 values, each 1 x 3 x 3 = 9 MACs -> 1728
    # conv2: output 4 x 6 x 8 = 192 values, each 2 input channels (of 4, 2 groups) x 1 x 1 -> 384
    assert macs["Conv"] == 1728 + 384
    # MatMul: (1, 192) x (192, 5): 5 outputs x 192 -> 960; Gemm: (1, 5) x (5, 3): 3 x 5 -> 15
    assert macs["MatMul"] == 960 and macs["Gemm"] == 15


def test_unknown_shape_is_an_error(tmp_path):
    p = tmp_path / "tiny.onnx"
    _tiny(p)
    with pytest.raises(ExportError, match="cannot infer"):
        count_macs(p, 8, 11)  # Flatten gives (1, 192) no more: the MatMul shapes clash, inference fails
