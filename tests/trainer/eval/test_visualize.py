"""sonar-visualize: one PNG per frame, list files through read_stems, one-line errors."""

from sonar_proposals.trainer.eval.visualize import main, split_names


def test_synthetic_frames_give_pngs(tmp_path, capsys):
    assert main(["--synthetic", "2", "--out", str(tmp_path / "fig")]) == 0
    paths = capsys.readouterr().out.split()
    assert [p.rsplit("/", 1)[-1] for p in paths] == ["synthetic-0.png", "synthetic-1.png"]
    assert all((tmp_path / "fig" / n).stat().st_size > 5000 for n in ("synthetic-0.png", "synthetic-1.png"))


def test_split_names_and_errors(tmp_path, capsys):
    (tmp_path / "splits").mkdir()
    (tmp_path / "splits" / "val.txt").write_text("# comment\na.png\n\n  b\n")
    assert split_names(tmp_path, "val") == ["a", "b"]
    other = tmp_path / "mine.txt"
    other.write_text("c\n")
    assert split_names(tmp_path, str(other)) == ["c"]
    assert main(["--data", str(tmp_path / "nowhere"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("sonar-visualize: error: ") and err.count("\n") == 1
