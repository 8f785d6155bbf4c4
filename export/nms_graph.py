"""The NMS kernel file the runtime ships (runtime/kernels/nms.onnx): one ONNX ``NonMaxSuppression`` node,
so that greedy NMS runs in onnxruntime's C++ instead of numpy (runtime/suppress.py).

The file is built here, with the ``onnx`` package the vehicle install does not have, and committed;
``tests/export/test_nms_graph.py`` rebuilds it and compares the bytes, so the shipped file is exactly
this graph. Rebuild after a change with ``python -m sonar_proposals.export.nms_graph``.
"""

from __future__ import annotations

import sys
from pathlib import Path

from ..runtime.suppress import NMS_FILE, NMS_INPUTS, NMS_OPSET, NMS_OUTPUT


def build_nms_graph() -> bytes:
    """Inputs ``boxes`` float32 (1, N, 4) xyxy, ``scores`` float32 (1, 1, N), ``max_output`` int64 (1,),
    ``iou`` float32 (1,); output ``selected`` int64 (M, 3) (batch, class, box index), best first."""
    from onnx import TensorProto, helper

    boxes, scores, max_output, iou = NMS_INPUTS
    node = helper.make_node("NonMaxSuppression", list(NMS_INPUTS), [NMS_OUTPUT], center_point_box=0)
    graph = helper.make_graph(
        [node],
        "sonar_proposals_nms",
        [
            helper.make_tensor_value_info(boxes, TensorProto.FLOAT, [1, "n", 4]),
            helper.make_tensor_value_info(scores, TensorProto.FLOAT, [1, 1, "n"]),
            helper.make_tensor_value_info(max_output, TensorProto.INT64, [1]),
            helper.make_tensor_value_info(iou, TensorProto.FLOAT, [1]),
        ],
        [helper.make_tensor_value_info(NMS_OUTPUT, TensorProto.INT64, ["m", 3])],
    )
    model = helper.make_model(
        graph, opset_imports=[helper.make_opsetid("", NMS_OPSET)], producer_name="sonar-proposals"
    )
    model.ir_version = 7  # onnxruntime >= 1.17 reads it
    return model.SerializeToString()


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    out = Path(args[0]) if args else NMS_FILE
    tmp = out.with_name(out.name + ".tmp")
    tmp.write_bytes(build_nms_graph())
    tmp.replace(out)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
