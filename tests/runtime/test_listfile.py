import pytest
from sonar_proposals.runtime.errors import ConfigError
from sonar_proposals.runtime.listfile import parse_stems, read_stems


def test_parse_stems_rules():
    text = "a\n  b.png  \n\n# a comment\nc.PNG\na\n\td\r\n"
    assert parse_stems(text) == ["a", "b", "c", "a", "d"]


def test_read_stems_missing_file_names_it(tmp_path):
    with pytest.raises(ConfigError, match="nope.txt: cannot read list file"):
        read_stems(tmp_path / "nope.txt")


def test_read_stems_reads_file(tmp_path):
    p = tmp_path / "val.txt"
    p.write_text("x-1\nx-2.png\n")
    assert read_stems(p) == ["x-1", "x-2"]
