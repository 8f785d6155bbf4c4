import json

import numpy as np
import pytest
from sonar_proposals.runtime.contract import MODEL_FULL_SCALE
from sonar_proposals.runtime.engine import Engine
from sonar_proposals.runtime.errors import ModelError
from sonar_proposals.runtime.loader import bundled_models, read_metadata

onnx = pytest.importorskip("onnx")


def rewrite(tmp_path, full_scale=None, max_side=None, intensity=None):
    """The bundled fast model without its rescorer, its ``input`` full_scale / ``max_side`` default /
    ``intensity`` set."""
    proto = onnx.load(str(bundled_models()["fast"]))
    props = {p.key: p.value for p in proto.metadata_props if p.key != "rescorer"}
    if intensity is not None:
        props["intensity"] = intensity
    if full_scale is not None:
        props["input"] = json.dumps({**json.loads(props["input"]), "full_scale": full_scale})
    if max_side is not None:
        props["defaults"] = json.dumps({**json.loads(props["defaults"]), "max_side": max_side})
    del proto.metadata_props[:]
    for k, v in props.items():
        proto.metadata_props.add(key=k, value=v)
    path = tmp_path / "m.onnx"
    onnx.save(proto, str(path))
    return path


def test_a_defaults_value_of_the_wrong_kind_is_one_line_naming_the_file(tmp_path):
    path = rewrite(tmp_path, max_side="768")  # a string where a number of pixels belongs
    with pytest.raises(ModelError, match=r"m\.onnx: defaults metadata max_side='768' is not a valid setting"):
        Engine(path).default_config()


def test_bundled_models_take_raw_8_bit_values():
    for path in bundled_models().values():
        info = read_metadata(path)
        assert info.full_scale == MODEL_FULL_SCALE == 255.0
        assert "full_scale" not in json.loads(info.metadata["input"])  # the contract's fallback applies


def test_full_scale_and_max_side_from_the_metadata(tmp_path):
    engine = Engine(rewrite(tmp_path, full_scale=65535, max_side=600))
    assert engine.info.full_scale == 65535.0 and engine.default_config().max_side == 600
    img = np.random.default_rng(0).integers(0, 65536, (400, 300), dtype=np.uint16)
    x, f = engine.working(img)
    assert f == 1
    np.testing.assert_array_equal(x, img.astype(np.float32))  # a 65535-unit model sees uint16 as is
    assert engine.factor(1200, 600) == 2


@pytest.mark.parametrize("value", [0, -1.0, "x", float("inf")])
def test_bad_full_scale(tmp_path, value):
    with pytest.raises(ModelError, match=r"m\.onnx: (input full_scale must be finite and > 0|invalid input)"):
        read_metadata(rewrite(tmp_path, full_scale=value))


def test_a_saturation_tail_needs_the_inputs_full_scale(tmp_path):
    """Version 3's ``top`` is where a pixel counts as saturated: the model's full scale, or one line."""
    from sonar_proposals.runtime.normalize import Intensity

    v3 = Intensity().to_json()
    assert read_metadata(rewrite(tmp_path, intensity=v3)).intensity == Intensity()
    with pytest.raises(
        ModelError, match=r"m\.onnx: intensity top 255.0 is not the input's full scale 65535.0"
    ):
        read_metadata(rewrite(tmp_path, full_scale=65535, intensity=v3))
    top = Intensity(top=65535.0).to_json()
    assert read_metadata(rewrite(tmp_path, full_scale=65535, intensity=top)).intensity.top == 65535.0
    assert read_metadata(rewrite(tmp_path, full_scale=65535, intensity=Intensity(version=2).to_json()))


def test_precision_int8_variant_beside_the_model(tmp_path, caplog):
    import logging

    from sonar_proposals.runtime.cpu import has_int8_dot
    from sonar_proposals.runtime.errors import ConfigError
    from sonar_proposals.runtime.loader import int8_variant, load_model

    path = rewrite(tmp_path)
    assert int8_variant(path) == tmp_path / "m.int8.onnx"
    with pytest.raises(ModelError, match="m.int8.onnx: int8 variant not found"):
        load_model(path, precision="int8")
    with pytest.raises(ConfigError, match="precision must be one of auto, fp32, int8"):
        load_model(path, precision="int4")
    with caplog.at_level(logging.INFO, logger="sonar_proposals.runtime.loader"):
        info = load_model(path)[1]
    assert (info.precision, info.path) == ("fp32", path) and "no m.int8.onnx)" in caplog.text
    # an "int8 variant" that is a copy of the fp32 file with its own id: which file ran is visible
    proto = onnx.load(str(path))
    for p in proto.metadata_props:
        if p.key == "model_id":
            p.value += "-int8"
    onnx.save(proto, str(tmp_path / "m.int8.onnx"))
    info = load_model(path, precision="int8")[1]
    assert (info.precision, info.path.name) == ("int8", "m.int8.onnx") and info.model_id.endswith("-int8")
    assert load_model(path, precision="fp32")[1].precision == "fp32"
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="sonar_proposals.runtime.loader"):
        info = load_model(path)[1]  # auto: a timed trial where the CPU has dot products, else fp32
    assert "trial" in caplog.text  # two layouts at least
    if has_int8_dot():
        assert info.path.name == f"m.{info.precision}.onnx".replace(".fp32", "")
    else:
        assert info.precision == "fp32" and "CPU without integer dot-product" in caplog.text
    assert Engine(path, precision="fp32").info.precision == "fp32"


def test_broken_int8_variant_is_passed_over_by_auto_only(tmp_path, caplog):
    import logging

    from sonar_proposals.runtime.cpu import has_int8_dot
    from sonar_proposals.runtime.loader import load_model

    path = rewrite(tmp_path)
    (tmp_path / "m.int8.onnx").write_bytes(b"half a file")  # an interrupted copy
    with pytest.raises(ModelError, match=r"m\.int8\.onnx: cannot load int8 model"):
        load_model(path, precision="int8")
    with caplog.at_level(logging.INFO, logger="sonar_proposals.runtime.loader"):
        info = load_model(path)[1]
    assert (info.precision, info.path) == ("fp32", path)
    if has_int8_dot():
        assert "m.int8.onnx does not load" in caplog.text
    assert load_model(path, precision="fp32")[1].precision == "fp32"


def test_bundled_tiny_has_an_int8_variant_that_agrees_with_fp32():
    import numpy as np
    from sonar_proposals.runtime.boxes import box_iou
    from sonar_proposals.runtime.cpu import has_int8_dot
    from sonar_proposals.runtime.loader import bundled_models, int8_variant, load_model
    from sonar_proposals.runtime.synth import synth_frame

    tiny = bundled_models()["tiny"]
    assert int8_variant(tiny).is_file() and "tiny.int8" not in bundled_models()
    s8, i8 = load_model(tiny, precision="int8")
    s32, i32 = load_model(tiny, precision="fp32")
    assert i8.model_id == i32.model_id + "-int8" and i8.rescorer == i32.rescorer
    x = synth_frame(5).image.astype(np.float32)[None, None]
    a, b = s32.run(None, {"frame": x}), s8.run(None, {"frame": x})
    err = max(float(np.abs(u - v).max()) for u, v in zip(a, b))
    # a different computation, close to the fp32 one; without integer dot products (AVX2 alone) some
    # 16-bit sums saturate: up to 0.19 on the six synthetic frames on an AMD EPYC, 0.13 on this one
    assert 0 < err < (0.1 if has_int8_dot() else 0.25)
    # the proposals: every synthetic object the fp32 file finds in its best 10, the int8 one finds in its
    # best 20 (the order of near-equal scores may change)
    e32, e8 = Engine(tiny, precision="fp32"), Engine(tiny, precision="int8")
    found = 0
    for seed in range(6):
        img = synth_frame(seed)
        hit32 = box_iou(img.boxes, e32.propose(img.image).boxes[:10]).max(1) >= 0.5
        hit8 = box_iou(img.boxes, e8.propose(img.image).boxes[:20]).max(1) >= 0.5
        assert (hit8 | ~hit32).all(), seed
        found += int(hit32.sum())
    assert found >= 4


def test_layout_asked_for_or_chosen_by_trial(tmp_path, caplog):
    import logging

    import numpy as np
    from sonar_proposals.runtime.errors import ConfigError
    from sonar_proposals.runtime.loader import load_model

    path = rewrite(tmp_path)
    with pytest.raises(ConfigError, match="layout must be one of auto, blocked, plain"):
        load_model(path, layout="nhwc")
    x = np.random.default_rng(0).uniform(0, 255, (1, 1, 200, 232)).astype(np.float32)
    outs = {}
    for layout in ("blocked", "plain"):
        caplog.clear()
        with caplog.at_level(logging.INFO, logger="sonar_proposals.runtime.loader"):
            sess, info = load_model(path, precision="fp32", layout=layout)
        assert info.layout == layout and f"{layout} asked for" in caplog.text and "trial" not in caplog.text
        outs[layout] = sess.run(None, {info.input_name: x})
    for a, b in zip(outs["blocked"], outs["plain"]):  # the same network, other kernels
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-4)
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="sonar_proposals.runtime.loader"):
        info = load_model(path, precision="fp32")[1]
    assert info.layout in ("blocked", "plain")
    assert "trial fp32 blocked" in caplog.text and "fp32 plain" in caplog.text


def test_int8_forced_without_integer_dot_products_warns(caplog, monkeypatch):
    """``precision="int8"`` on a CPU without VNNI or ARM dot products (where auto would run fp32, and
    the 8-bit kernels can saturate) logs a warning naming the file, once per file however many engines
    load it; with dot products it does not."""
    import logging

    from sonar_proposals.runtime import loader as model
    from sonar_proposals.runtime.cpu import has_int8_dot

    monkeypatch.setattr(model, "_WARNED_INT8", set())  # other tests may have forced it already
    tiny = model.bundled_models()["tiny"]
    needle = "tiny.int8.onnx: int8 asked for on a CPU without integer dot-product"
    with caplog.at_level(logging.WARNING, logger="sonar_proposals.runtime.loader"):
        model.load_model(tiny, precision="int8")
        model.load_model(tiny, precision="int8")
        model.load_model(tiny)  # auto never warns
    assert caplog.text.count(needle) == (0 if has_int8_dot() else 1)
