"""The shipped NMS kernel file is exactly the graph export/nms_graph.py builds."""

import onnx
from sonar_proposals.export.nms_graph import build_nms_graph
from sonar_proposals.runtime.suppress import NMS_FILE, NMS_INPUTS, NMS_OUTPUT


def test_shipped_file_is_the_built_graph():
    built = build_nms_graph()
    assert NMS_FILE.read_bytes() == built, "rebuild with python -m sonar_proposals.export.nms_graph"
    model = onnx.load_from_string(built)
    onnx.checker.check_model(model)
    assert [n.op_type for n in model.graph.node] == ["NonMaxSuppression"]
    assert tuple(i.name for i in model.graph.input) == NMS_INPUTS
    assert [o.name for o in model.graph.output] == [NMS_OUTPUT]


def test_main_writes_atomically(tmp_path):
    from sonar_proposals.export.nms_graph import main

    out = tmp_path / "nms.onnx"
    assert main([str(out)]) == 0
    assert out.read_bytes() == build_nms_graph() and not list(tmp_path.glob("*.tmp"))
