"""``gazeshare import`` and ``read_recordings`` end to end: real files, the
synthetic lab layout (BVH + gaze.csv with a clock sidecar), errors and atomic output."""

import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from gazeshare.cli.main import main
from gazeshare.importers import detect_format, read_recordings
from gazeshare.errors import InputError

DATA = Path(__file__).parent / "data" / "importers"
DYN = DATA / "salient360" / "rawDataDyn1.csv"


def test_import_salient360_writes_both_tables(tmp_path, capsys):
    out = tmp_path / "out" / "s360.csv"
    assert main(["import", str(DYN), "-o", str(out)]) == 0
    rec = pd.read_csv(out)
    end = pd.read_csv(tmp_path / "out" / "s360.endpoints.csv")
    side = json.loads((tmp_path / "out" / "s360.import.json").read_text())
    assert len(end) > 10 and set(rec["trial"]) == set(end["trial"])
    for c in (
        "subject",
        "trial",
        "time_s",
        "target_yaw_deg",
        "target_pitch_deg",
        "eye_yaw_deg",
        "head_yaw_deg",
    ):
        assert c in rec.columns
    assert "torso_yaw_deg" not in rec.columns and "time_s" not in end.columns
    assert side["head_reference"] == "world" and side["torso_measured"] is False
    assert side["sources"][0]["format"] == "salient360"
    err = capsys.readouterr().err
    assert "salient360" in err and "wrote" in err
    np.testing.assert_allclose(
        end["eye_yaw_deg"] + end["head_yaw_deg"], end["target_yaw_deg"], atol=1e-3
    )


def test_import_endpoints_only_parquet(tmp_path):
    out = tmp_path / "e.parquet"
    assert (
        main(
            [
                "import",
                str(DATA / "pupil_invisible_trampoline_01"),
                "--endpoints",
                "--quiet",
                "-o",
                str(out),
            ]
        )
        == 0
    )
    end = pd.read_parquet(out)
    assert "time_s" not in end.columns and len(end) >= 1
    # somersaults: no target beyond +-90 deg pitch, the inverted trials flagged
    assert end["target_pitch_deg"].abs().max() <= 90 and end["target_yaw_deg"].abs().max() <= 180
    assert end["quality"].str.contains("non_upright").any()
    assert not (tmp_path / "e.endpoints.parquet").exists()


@pytest.fixture(scope="module")
def synthetic_lab(tmp_path_factory):
    out = tmp_path_factory.mktemp("syn")
    assert (
        main(
            ["synth", "-o", str(out), "--subjects", "1", "--trials", "6", "--seed", "3", "--quiet"]
        )
        == 0
    )
    return out


def test_synthetic_lab_folder_with_known_onsets(synthetic_lab):
    """The synthetic lab layout: gaze.csv + mocap.bvh + clocks.json + trials.csv is one
    eye + body recording on one clock, one trial per known target onset."""
    lab = synthetic_lab / "lab" / "s0000"
    rec, end, info = read_recordings([lab])
    src = info["sources"][0]
    assert (
        src["format"] == "neon+bvh" and info["head_reference"] == "torso" and info["torso_measured"]
    )
    assert any("clocks.json" in n for n in src["notes"]) and any(
        "known target onsets" in n for n in src["notes"]
    )
    truth = pd.read_csv(synthetic_lab / "endpoints.csv")
    assert end["trial"].tolist() == truth["trial"].tolist()
    np.testing.assert_allclose(end["target_yaw_deg"], truth["target_yaw_deg"])  # from trials.csv
    for c in ("head_yaw_deg", "torso_yaw_deg", "root_yaw_deg", "head_pitch_deg"):
        np.testing.assert_allclose(end[c], truth[c], atol=1.5, err_msg=c)
    onset = pd.read_csv(synthetic_lab / "truth" / "trials.csv")["eye_onset_s"]
    # detection sees the movement once it leaves the noise: at or a little after the
    # model's nominal eye onset (whose first milliseconds move slowly)
    lag = end["latency_s"] - onset
    assert (lag > -0.02).all() and (lag < 0.08).all()
    assert (rec.groupby("trial")["time_s"].min() < 0).all()  # time from the target onset


@pytest.mark.parametrize("body, needle", [
    ("onset_s\n1\n1\n", "lines 2 and 3: the same onset time (1) twice"),
    ("onset_s,trial\n1,0\n2,0\n", "lines 2 and 3: the same trial (0) twice"),
    ("onset_s,trial\n1,x\n", "line 2: column 'trial': 'x' is not a number"),
    ("onset_s,trial\n1,1.5\n", "line 2: column 'trial': '1.5' is not an integer"),
    ("onset_s,target_yaw_deg,target_pitch_deg\n1,abc,0\n",
     "line 2: column 'target_yaw_deg': 'abc' is not a number within +-180"),
    ("onset_s,target_yaw_deg,target_pitch_deg\n1,0,inf\n",
     "line 2: column 'target_pitch_deg': 'inf' is not a number within +-90"),
    ("onset_s,target_yaw_deg\n1,30\n",
     "column 'target_yaw_deg' without 'target_pitch_deg': a target direction needs both"),
], ids=["same-time", "same-trial", "text-trial", "fractional-trial", "text-target",
        "infinite-target", "yaw-without-pitch"])
def test_bad_onset_files_are_one_line(synthetic_lab, tmp_path, capsys, body, needle):
    """--onsets: one onset per trial, trial ids integers, targets angles (before: two
    trials cut at one onset, exit 0; a text or fractional trial id a pandas traceback)."""
    onsets = tmp_path / "on.csv"
    onsets.write_text(body)
    out = tmp_path / "o.csv"
    code = main(["import", str(synthetic_lab / "lab" / "s0000"), "--onsets", str(onsets),
                 "-o", str(out), "--quiet"])
    err = capsys.readouterr().err
    assert code == 1 and needle in err and str(onsets) in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1 and not out.exists()


def test_one_gaze_shift_answers_one_onset(synthetic_lab, tmp_path):
    """Onsets 10 ms apart: each shift is the trial of the first onset it answers only (before,
    a shift starting within 50 ms of several onsets was written as each one's trial; 200,000
    onsets 0.1 ms apart made an endpoint table of 18,539 copies of a few shifts)."""
    lab = synthetic_lab / "lab" / "s0000"
    onset = pd.read_csv(lab / "trials.csv")["onset_session_s"].to_numpy()
    _, once, _ = read_recordings([lab], onsets=pd.DataFrame({"onset_s": onset}))
    dense = np.sort(np.concatenate([onset, onset + 0.01, onset + 0.02]))
    _, end, _ = read_recordings([lab], onsets=pd.DataFrame({"onset_s": dense}))
    assert not end.duplicated(["onset_s"]).any()  # no shift written twice
    assert set(once["onset_s"]) <= set(end["onset_s"])  # later onsets take later shifts


def test_synthetic_lab_folder_detected_shifts(synthetic_lab):
    lab = synthetic_lab / "lab" / "s0000"
    rec, end, info = read_recordings([lab], use_trials_file=False)
    truth = pd.read_csv(lab / "trials.csv")
    # every true target shift is found (the synthetic session also jumps back to rest
    # between trials, which is a gaze shift too)
    for yaw, pitch in truth[["target_yaw_deg", "target_pitch_deg"]].to_numpy():
        d = np.hypot(end["target_yaw_deg"] - yaw, end["target_pitch_deg"] - pitch)
        assert d.min() < 3.0, (yaw, pitch)
    # the same files given one by one make the same recording
    _, end2, _ = read_recordings([lab / "gaze.csv", lab / "mocap.bvh"], use_trials_file=False)
    pd.testing.assert_frame_equal(end.drop(columns="source"), end2.drop(columns="source"))
    bad = pd.DataFrame({"onset": [1.0]})
    with pytest.raises(InputError, match="no onset column"):
        read_recordings([lab], onsets=bad)


def test_errors_are_one_line_and_leave_nothing(tmp_path, capsys):
    bad = tmp_path / "gaze.csv"
    bad.write_text("timestamp [ns];azimuth [deg];elevation [deg]\n1;2;3\n")
    out = tmp_path / "o.csv"
    assert main(["import", str(bad), "-o", str(out)]) == 1
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "semicolons" in err and str(bad) in err
    assert not list(tmp_path.glob("o*"))
    readme = tmp_path / "notes.txt"
    readme.write_text("hello, world\n")
    assert main(["import", str(readme), "-o", str(out)]) == 1
    err = capsys.readouterr().err
    assert "in none of the layouts gazeshare reads" in err and "--columns MAP.json" in err
    assert main(["import", str(DYN), "-o", str(tmp_path / "x.txt")]) == 1
    assert ".csv or .parquet" in capsys.readouterr().err
    assert main(["import", str(tmp_path / "missing.csv"), "-o", str(out)]) == 1
    assert "No such file" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exit_info:
        main(["import", str(DYN), "--format", "nope", "-o", str(out)])
    assert exit_info.value.code == 2 and "invalid choice" in capsys.readouterr().err
    # a BVH walk has no gaze shifts to segment
    assert main(["import", str(DATA / "bvh" / "cmu_12_01_walk.bvh"), "-o", str(out)]) == 1
    assert "no gaze shifts found" in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.parametrize("subject, said", [("", "must not be empty"), ("  ", "must not be empty"),
                                            ("a\nb", "must be printable text")])
def test_subject_id_must_be_printable_text(tmp_path, capsys, subject, said):
    """An empty --subject was dropped for the file name without a word, and one with a line
    break was written into every row: refused as a usage error."""
    out = tmp_path / "o.csv"
    with pytest.raises(SystemExit) as exit_info:
        main(["import", str(DYN), "--subject", subject, "-o", str(out)])
    err = capsys.readouterr().err
    assert exit_info.value.code == 2 and f"argument --subject: {said}" in err
    assert not out.exists()


def test_a_common_rate_too_slow_for_two_samples_is_one_line(tmp_path, capsys):
    """--rate 1e-9: a grid of one sample (was a numpy ValueError traceback from
    np.gradient in the head-motion context)."""
    out = tmp_path / "o.csv"
    assert main(["import", str(DYN), "--rate", "1e-9", "-o", str(out), "--quiet"]) == 1
    err = capsys.readouterr().err.strip()
    assert "a common rate of 1e-09 Hz (--rate) gives 1 sample over the" in err
    assert err.count("\n") == 0 and "Traceback" not in err and not out.exists()


def test_existing_output_survives_a_failed_import(tmp_path):
    out = tmp_path / "t.csv"
    assert main(["import", str(DYN), "--quiet", "-o", str(out)]) == 0
    before = out.read_bytes()
    cut = tmp_path / "cut.csv"
    text = DYN.read_text()
    cut.write_text(text[: len(text) - 50])
    assert main(["import", str(cut), "--quiet", "-o", str(out)]) == 1
    assert out.read_bytes() == before


def test_format_detection_and_tables_are_not_reimported(tmp_path):
    assert detect_format(DATA / "bvh" / "cmu_12_01_walk.bvh") == ("bvh", "file")
    assert detect_format(DATA / "pupil_invisible_trampoline_01") == ("neon", "folder")
    assert detect_format(DATA / "salient360" / "rawDataStatic1.csv") == ("salient360", "file")
    table = tmp_path / "t.csv"
    pd.DataFrame({"subject": ["a"], "trial": [0], "target_yaw_deg": [10.0]}).to_csv(
        table, index=False
    )
    assert detect_format(table) == ("table", "file")
    with pytest.raises(InputError, match="already a gazeshare measurement table"):
        read_recordings([table])


def test_explicit_format_and_offset(tmp_path):
    folder = tmp_path / "rec"
    shutil.copytree(DATA / "pupil_invisible_trampoline_01", folder)
    _, end0, info0 = read_recordings([folder], format="neon")
    _, end1, info1 = read_recordings([folder], format="neon", offset_s=0.05)
    assert info1["sources"][0]["alignment"]["offsets_s"] == {"head": 0.05}
    assert len(end0) > 0 and len(end1) > 0


def test_endpoint_table_passes_the_calibration_checks():
    """Contract with gazeshare.fitting: the imported endpoint table is a valid measurement table."""
    from gazeshare.fitting import check_table

    _, end, _ = read_recordings([DYN])
    clean, info = check_table(end, "imported")
    assert info.kind == "endpoints" and info.joints == ("eye", "head") and info.fold_torso
    assert len(clean) == len(end)


def test_cli_format_choices_match_the_readers():
    """cli/_import.py spells the formats out (no importer import at parser setup):
    they must stay the readers' list."""
    from gazeshare.cli import _import
    from gazeshare.importers import FORMATS

    assert _import.FORMATS == ("auto", *FORMATS)


def test_import_says_usable_and_reads_clocks_json(synthetic_lab, tmp_path, capsys):
    """The counts say what calibrate will fit ('usable': no excluding flag), and a recording
    that ships a clocks.json says its offset comes from there, not 'unknown'."""
    from gazeshare.fitting import EXCLUDE_FLAGS

    out = tmp_path / "lab.csv"
    assert main(["import", str(synthetic_lab / "lab" / "s0000"), "-o", str(out)]) == 0
    err = capsys.readouterr().err
    end = pd.read_csv(tmp_path / "lab.endpoints.csv")
    usable = int(end["quality"].str.split(";").map(lambda f: not set(f) & set(EXCLUDE_FLAGS))
                 .sum())
    assert f"{len(end)} shifts ({usable} usable by calibrate, " in err
    assert "clock offset from clocks.json" in err and "clock offset unknown" not in err


@pytest.mark.parametrize("field,value,message", [
    ("rate_hz", 12.0, r"bvh.rate_hz 12 Hz contradicts the BVH file's Frame Time \(120 Hz\)"),
    ("frames", 5, r"bvh.frames is 5 but .*mocap.bvh has \d+ frames"),
    ("file", "other.bvh", r"bvh.file is 'other.bvh' but the folder's BVH is 'mocap.bvh'"),
])
def test_a_clocks_json_of_another_recording_is_refused(synthetic_lab, tmp_path, capsys, field,
                                                       value, message):
    """clocks.json describes the folder's BVH: a rate, frame count or file name that
    contradicts it is one line (a rate of 12 Hz for a 120 Hz file stretched the body 10x)."""
    import json
    import re
    import shutil

    lab = tmp_path / "lab"
    shutil.copytree(synthetic_lab / "lab" / "s0000", lab)
    doc = json.loads((lab / "clocks.json").read_text())
    doc["bvh"][field] = value
    (lab / "clocks.json").write_text(json.dumps(doc))
    assert main(["import", str(lab), "-o", str(tmp_path / "o.csv"), "--quiet"]) == 1
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "clocks.json" in err and re.search(message, err), err
    assert not (tmp_path / "o.csv").exists()


def test_a_huge_offset_is_named_in_a_short_message(synthetic_lab, tmp_path, capsys):
    """--offset-s 1e300: the streams do not overlap, said in a line that prints the time
    in three digits (before: a 300-digit number)."""
    code = main(["import", str(synthetic_lab / "lab" / "s0000"), "--offset-s", "1e300",
                 "-o", str(tmp_path / "o.csv"), "--quiet"])
    err = capsys.readouterr().err
    assert code == 1 and "do not overlap in time" in err and "1e+300..1e+300 s" in err
    assert len(err.strip().splitlines()) == 1 and len(err) < 400


def test_an_output_under_a_file_is_named_for_what_it_is(synthetic_lab, tmp_path, capsys):
    (tmp_path / "f").write_text("x")
    code = main(["import", str(synthetic_lab / "lab" / "s0000"),
                 "-o", str(tmp_path / "f" / "o.csv"), "--quiet"])
    err = capsys.readouterr().err
    assert code == 1 and f"{tmp_path / 'f'}: a file, where a folder of the output's path" in err
    assert (tmp_path / "f").read_text() == "x"


@pytest.mark.parametrize("row, cell, value, message", [
    (2, 3, "inf", r"column 'onset_gaze_timestamp_ns': 'inf' is not a nanosecond timestamp"),
    (2, 3, "99999999999999999999999", r"'99999999999999999999999' is not a nanosecond"),
    (2, 3, "-9223372036854775000", r"line 3: the onset lies at .* outside the recording"),
    (2, 0, "-7", r"line 3: column 'trial': '-7' is not a trial id"),
])
def test_onsets_that_are_not_this_recordings_are_refused(synthetic_lab, tmp_path, capsys, row,
                                                         cell, value, message):
    """An onset time that is no integer nanosecond, lies outside the recording, or a trial id
    below 0 (ids were shifted to make it 0): one line, not a trial silently left out."""
    import re
    import shutil

    lab = tmp_path / "lab"
    shutil.copytree(synthetic_lab / "lab" / "s0000", lab)
    lines = (lab / "trials.csv").read_text().splitlines()
    cells = lines[row].split(",")
    cells[cell] = value
    lines[row] = ",".join(cells)
    (lab / "trials.csv").write_text("\n".join(lines) + "\n")
    assert main(["import", str(lab), "-o", str(tmp_path / "o.csv"), "--quiet"]) == 1
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "trials.csv" in err and re.search(message, err), err
