"""benchmarks/frame_sizes.py on two small sizes, both pixel types: a table row each, finite figures."""

from __future__ import annotations


def test_help_names_what_it_measures(bench):
    out = bench("frame_sizes", "--help").out
    assert "Milliseconds per frame and peak memory of ``Engine.propose``" in out
    for flag in ("--model", "--repeats", "--max-side", "--sizes", "--dtypes"):
        assert flag in out


def test_a_row_per_size_and_dtype(bench):
    r = bench(
        "frame_sizes",
        "--sizes",
        "320x480,1200x600",
        "--dtypes",
        "uint8,float32",
        "--repeats",
        "1",
        "--max-side",
        "512",
    )
    assert "max_side 512" in r.out.splitlines()[0]
    rows = [line for line in r.out.splitlines() if line.startswith("| ") and "x" in line.split("|")[1]]
    assert len(rows) == 5  # the header and four rows
    # 1200 / 512 rounds up to a factor of 3: the network sees 400 x 200 (runtime/pixels.py working_factor)
    for size, factor, sees in (("320 x 480", 1, "320 x 480"), ("1200 x 600", 3, "400 x 200")):
        for dtype in ("uint8", "float32"):
            ms, first, peak, loaded, with_frame = r.figures(
                rf"^\| {size} \| {dtype} \| {factor} \| {sees} \| {{N}} \| {{N}} \| {{N}} \| {{N}} \| {{N}} \|$"
            )
            assert ms > 0 and first > 0 and with_frame > 0 and peak >= loaded > 0
    assert r.figures(r"^\| 320 x 480 \| uint8 \| 1 \| 320 x 480 \| {N} \| {N} \|")[1] == 1.0


def test_bad_size_one_line(bench):
    r = bench("frame_sizes", "--sizes", "320x480,12", rc=2)
    assert (
        r.err.splitlines()[-1] == "frame_sizes.py: error: argument --sizes: expected WIDTHxHEIGHT, got '12'"
    )
