"""One overwrite rule for every verb that writes: new paths are written, what gazeshare wrote
(unchanged) is replaced, anything else is refused unless --force; progress bars after the
inputs are checked, with correct counts; a bare run says what it did and asks for an input."""

import hashlib
import json

import pytest

from gazeshare.cli.main import main


def _err_lines(capsys):
    return capsys.readouterr().err.strip().splitlines()


def test_run_outputs_follow_the_rule(tmp_path, capsys):
    trace = tmp_path / "trace.csv"
    args = ["run", "--trace", str(trace), "--seconds", "0.2"]
    assert main(args) == 0 and trace.is_file()
    assert main(args) == 0  # ours, unchanged: replaced
    trace.write_text(trace.read_text() + "edited by hand\n")
    capsys.readouterr()
    assert main(args) == 1  # changed since: refused
    (line,) = _err_lines(capsys)
    assert "trace.csv: exists and was not written by gazeshare" in line and "--force" in line
    assert trace.read_text().endswith("edited by hand\n")
    assert main(args + ["--force"]) == 0
    assert not trace.read_text().endswith("edited by hand\n")
    notes = tmp_path / "notes.csv"
    notes.write_text("precious")
    bvh = tmp_path / "m.bvh"
    assert main(["run", "--trace", str(trace), "--bvh", str(bvh), "--timeline", str(notes),
                 "--seconds", "0.2"]) == 1
    assert notes.read_text() == "precious" and not bvh.exists()  # refused before running
    record = json.loads((tmp_path / ".gazeshare-written.json").read_text())
    assert record["format"] == "gazeshare.written" and record["schema_version"] == 1
    assert set(record["files"]) == {"trace.csv"}


def test_an_output_set_is_hashed_once_and_recorded_once(tmp_path, monkeypatch):
    """A run writing three files as one set: each file's sha256 is taken once (before its
    rename; the final record reuses it) and the folder's record is written twice (before
    the renames, then the final record), not once per file."""
    from gazeshare.cli import _overwrite

    hashed, written = [], []
    real_hash, real_write = _overwrite._hash, _overwrite._write_record
    monkeypatch.setattr(_overwrite, "_hash", lambda fh: hashed.append(fh.name) or real_hash(fh))
    monkeypatch.setattr(_overwrite, "_write_record",
                        lambda folder, files: written.append(dict(files))
                        or real_write(folder, files))
    trace = tmp_path / "trace.csv"
    assert main(["run", "--trace", str(trace), "--bvh", str(tmp_path / "m.bvh"),
                 "--characters", "2", "--seconds", "0.2"]) == 0
    names = ("trace.csv", "m_0.bvh", "m_1.bvh")
    assert len(hashed) == 3 and len(written) == 2
    assert set(written[0]) == set(written[1]) == set(names)
    record = json.loads((tmp_path / ".gazeshare-written.json").read_text())["files"]
    for name in names:
        data = (tmp_path / name).read_bytes()
        assert record[name]["sha256"] == hashlib.sha256(data).hexdigest()
        assert record[name]["size"] == len(data)
    assert main(["run", "--trace", str(trace), "--bvh", str(tmp_path / "m.bvh"),
                 "--characters", "2", "--seconds", "0.2"]) == 0  # ours: replaced


def test_figures_use_out_and_the_rule(tmp_path, capsys):
    out = tmp_path / "figs"
    out.mkdir()
    (out / "share_curves.png").write_bytes(b"someone else's figure")
    assert main(["figures", "-o", str(out)]) == 1
    assert "share_curves.png: exists and was not written by gazeshare" in _err_lines(capsys)[0]
    assert main(["figures", "--out", str(out), "--force"]) == 0
    assert (out / "share_curves.png").read_bytes()[:4] == b"\x89PNG"
    assert main(["figures", "-o", str(out)]) == 0  # now ours
    with pytest.raises(SystemExit):
        main(["figures", "--output", str(out)])  # one convention: -o/--out


def test_synth_folder_rule_and_progress_counts(tmp_path, capsys):
    out = tmp_path / "cohort"
    args = ["synth", "-o", str(out), "--subjects", "3", "--trials", "4", "--endpoints",
            "--no-lab-formats", "--format", "csv"]
    assert main(args) == 0
    err = capsys.readouterr().err
    assert "3/3" in err and "4/3" not in err  # the bar counts subjects, and only them
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["schema_version"] == 1 and "version" not in manifest
    assert main(args) == 0  # an unchanged cohort gazeshare wrote: replaced
    (out / "my_notes.txt").write_text("precious")
    capsys.readouterr()
    assert main(args) == 1
    (line,) = _err_lines(capsys)
    assert "holds files gazeshare did not write" in line and "my_notes.txt" in line
    (out / "old").mkdir()
    (out / "old" / "stale.csv").write_text("an earlier study")
    assert main(args + ["--force"]) == 0
    # --force replaces the folder as a whole: nothing that was there before stays
    manifest = json.loads((out / "manifest.json").read_text())
    assert sorted(p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file()) == \
        sorted(list(manifest["files"]) + ["manifest.json"])
    assert not list(tmp_path.glob(".*tmp*"))  # no temporary folder left beside it


def test_calibrate_checks_its_input_before_any_bar(tmp_path, capsys):
    assert main(["calibrate", str(tmp_path / "missing.csv"), "-o", str(tmp_path / "o")]) == 1
    (line,) = _err_lines(capsys)  # one line, no progress bar drawn
    assert "missing.csv" in line


def test_bare_run_says_what_it_did_and_asks_for_an_input(capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["run"]) == 0
    captured = capsys.readouterr()
    summary, idle, nothing = captured.out.strip().splitlines()
    assert "600 ticks" in summary and captured.err == ""
    assert "no input given: the character idled for 10 s" in idle and "--cues" in idle
    assert "nothing was written" in nothing and "--trace" in nothing
    assert list(tmp_path.iterdir()) == []


def test_run_without_cues_says_what_it_did(tmp_path, capsys):
    assert main(["run", "--trace", str(tmp_path / "t.csv"), "--seconds", "0.5"]) == 0
    out = capsys.readouterr().out
    assert "no input given" in out and "idled for 0.5 s" in out
