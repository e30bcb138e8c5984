"""`gazeshare calibrate` end to end on a small cohort: files, report, validation, exit codes."""

import json

import numpy as np
import pandas as pd
import pytest

from gazeshare.cli.main import main
from gazeshare.data_synthetic import sample_cohort
from gazeshare.model._paramfile import load_params


@pytest.fixture(scope="module")
def cohort_csv(tmp_path_factory):
    folder = tmp_path_factory.mktemp("cohort")
    # 48 trials per subject: the same padded solver shape as the real recordings below
    # (at most 43 trials per recording), so the module compiles the share solver once
    c = sample_cohort(21, 3, 48, endpoints_only=True, yaw_range_deg=(-150.0, 150.0))
    path = folder / "endpoints.csv"
    c.endpoints.to_csv(path, index=False)
    return path


def _leftovers(folder):
    return [p.name for p in folder.iterdir() if ".partial-" in p.name or ".old-" in p.name]


def test_calibrate_per_subject(cohort_csv, tmp_path, capsys):
    out = tmp_path / "cal"
    assert main(["calibrate", str(cohort_csv), "-o", str(out)]) == 0
    said = capsys.readouterr().out
    assert "calibrated 3 unit(s)" in said and "report.md" in said
    manifest = json.loads((out / "calibration.json").read_text())
    assert manifest["level"] == "subject" and len(manifest["units"]) == 3
    for rel in manifest["files"]:
        assert (out / rel).is_file(), rel
    for unit, rel in manifest["params"].items():
        pf = load_params(out / rel)
        assert pf.uncertainty["share.alpha"]["identified"] is True
        assert pf.provenance["inputs"][0]["sha256"]
        assert pf.provenance["extra"]["unit"] == unit
    v = pd.read_csv(out / "validation.csv")
    assert list(v.columns[:11]) == ["unit", "group", "parameter", "reference",
                                    "reference_source", "fitted", "ci95_low", "ci95_high", "std",
                                    "identified", "verdict"]
    assert len(v) == 3 * 8 and set(v["verdict"]) <= {"consistent", "differs", "not identified"}
    assert set(v["reference_source"]) == {"paper"}
    report = (out / "report.md").read_text()
    assert "## Summary" in report and "figures/share_yaw.png" in report
    assert "Timing not fitted: the input has no time courses" in report
    assert (out / "figures" / "share_yaw.png").stat().st_size > 1000
    assert not _leftovers(tmp_path)
    # a second run replaces a previous calibration entirely
    assert main(["calibrate", str(cohort_csv), "-o", str(out), "--by", "group", "--quiet",
                 "--no-figures"]) == 0
    groups = set(pd.read_csv(cohort_csv)["group"])
    assert {p.stem for p in (out / "params").iterdir()} == groups
    assert not (out / "figures").exists() and not _leftovers(tmp_path)


def test_calibrate_by_group(cohort_csv, tmp_path):
    out = tmp_path / "g"
    assert main(["calibrate", str(cohort_csv), "-o", str(out), "--by", "group", "--quiet",
                 "--no-figures"]) == 0
    groups = sorted(pd.read_csv(cohort_csv)["group"].unique())
    assert sorted(p.stem for p in (out / "params").iterdir()) == groups
    # population statistics from unpooled subject fits: one subject per group here, so a
    # mean without an interval, and no difference can be estimated
    g = pd.read_csv(out / "groups.csv")
    rows = g[g["kind"] == "group"]
    assert set(rows["group"]) == set(groups) and len(rows) == 8 * len(groups)
    assert (rows["n_subjects"] <= 1).all() and rows["ci95_low"].isna().all()
    assert set(rows["verdict"]) == {"no interval (fewer than 2 subjects)"}
    diffs = g[g["kind"] == "difference"]
    assert len(diffs) == 8 * 3 and set(diffs["verdict"]) == {"not estimable"}
    report = (out / "report.md").read_text()
    assert "## Groups: population mean, between-subject SD, differences" in report
    assert "fitted to each group's trials as one unit" in report


def test_calibrate_start_rule(cohort_csv, tmp_path, capsys):
    ends = pd.read_csv(cohort_csv)
    n = len(ends)
    eye = np.zeros(n)
    eye[::4] = 15.0  # every 4th trial starts with the eye off centre
    head = np.zeros(n)
    head[1::8] = -12.0  # ... and every 8th (another one) with the head turned on the torso
    data = ends.assign(eye_start_yaw_deg=eye, eye_start_pitch_deg=0.0, head_start_yaw_deg=head)
    path = tmp_path / "starts.csv"
    data.to_csv(path, index=False)
    out = tmp_path / "s"
    # by default every trial is fitted (the start is an input of the eye-range model)
    assert main(["calibrate", str(path), "-o", str(out), "--no-figures", "--quiet"]) == 0
    assert json.loads((out / "calibration.json").read_text())["input"]["trials_used"] == n
    assert main(["calibrate", str(path), "-o", str(out), "--no-figures", "--no-timing",
                 "--rest-starts-only"]) == 0
    said = capsys.readouterr().out
    n_off = int((eye > 10).sum() + (np.abs(head) > 10).sum())
    assert f"start position: {n_off} of {n} trials left out" in said
    st = json.loads((out / "calibration.json").read_text())["input"]["starts"]
    assert st["used"] == n - n_off and st["left_out_by_reason"]["eye_off_centre"] == (eye > 10).sum()
    assert "only trials starting near rest are fitted" in (out / "report.md").read_text()
    v = pd.read_csv(out / "validation.csv")
    assert v.groupby("unit")["n_trials"].first().sum() == n - n_off
    # a looser threshold keeps the 12-deg heads
    assert main(["calibrate", str(path), "-o", str(out), "--no-figures", "--quiet",
                 "--rest-starts-only", "--max-start-deg", "13"]) == 0
    st = json.loads((out / "calibration.json").read_text())["input"]["starts"]
    assert st["left_out"] == int((eye > 13).sum())
    # no trial left: one line, exit 1
    data.assign(eye_start_yaw_deg=30.0).to_csv(path, index=False)
    assert main(["calibrate", str(path), "-o", str(tmp_path / "x"), "--quiet",
                 "--rest-starts-only"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no trial left" in err[0] and "starts near rest" in err[0]


def test_calibrate_several_blocks_of_one_subject(cohort_csv, tmp_path, capsys):
    """One subject's blocks in several files that each number their trials from 0; a block
    whose every trial is excluded is counted and reported, the others are fitted."""
    ends = pd.read_csv(cohort_csv)
    paths = []
    cuts = np.linspace(0, len(ends), 4).astype(int)
    parts = [ends.iloc[a:b] for a, b in zip(cuts[:-1], cuts[1:])]
    for b, part in enumerate(parts):
        part = part.assign(trial=part.groupby("subject").cumcount(), quality="ok")
        if b == 2:
            part = part.assign(quality="blink")  # every trial of this block excluded
        paths.append(tmp_path / f"A{b + 1}.csv")
        part.to_csv(paths[-1], index=False)
    out = tmp_path / "blocks"
    assert main(["calibrate", *map(str, paths), "-o", str(out), "--no-figures"]) == 0
    said = capsys.readouterr().out
    assert "left out " in said and "block A3: all" in said
    manifest = json.loads((out / "calibration.json").read_text())
    n_used = len(parts[0]) + len(parts[1])
    assert manifest["input"]["trials_used"] == n_used
    assert "Block A3" in (out / "report.md").read_text()


@pytest.mark.parametrize("mutate, code, text", [
    pytest.param(lambda d: d.drop(columns=["subject"]), 1, "missing column 'subject'",
                 id="missing-column"),
    pytest.param(lambda d: d.rename(columns={"eye_yaw_deg": "eye_yaw_rad"}), 1, "radians",
                 id="radians"),
    pytest.param(lambda d: d.assign(eye_yaw_deg=float("nan"), eye_pitch_deg=float("nan"),
                                    head_yaw_deg=float("nan"), head_pitch_deg=float("nan"),
                                    torso_yaw_deg=float("nan"), torso_pitch_deg=float("nan")),
                 1, "measured joints: none", id="no-finite-angles"),
])
def test_bad_tables_exit_1_with_one_line(cohort_csv, tmp_path, capsys, mutate, code, text):
    bad = tmp_path / "bad.csv"
    mutate(pd.read_csv(cohort_csv)).to_csv(bad, index=False)
    out = tmp_path / "out"
    assert main(["calibrate", str(bad), "-o", str(out), "--quiet"]) == code
    err = capsys.readouterr().err.strip()
    assert text in err and err.count("\n") == 0 and "Traceback" not in err
    assert not out.exists() and not _leftovers(tmp_path)


def test_a_table_given_twice_is_refused(cohort_csv, tmp_path, capsys):
    """The same table twice (or once more through a link, or a copy of it) would be fitted
    as two blocks of the same subjects, every trial counted twice: refused in one line,
    nothing written."""
    link = tmp_path / "again.csv"
    link.symlink_to(cohort_csv)
    copy = tmp_path / "copy.csv"
    copy.write_bytes(cohort_csv.read_bytes())
    for second, said in ((cohort_csv, "given twice; give each input once"),
                         (link, f"given twice (the same file as {cohort_csv})"),
                         (copy, f"copy.csv: the same bytes as {cohort_csv} (a copy)")):
        out = tmp_path / "out"
        assert main(["calibrate", str(cohort_csv), str(second), "-o", str(out),
                     "--quiet"]) == 1
        err = capsys.readouterr().err.strip()
        assert said in err and err.count("\n") == 0 and "Traceback" not in err
        assert not out.exists()


@pytest.mark.parametrize("make, text", [
    (lambda d, p: d.rename(columns=lambda c: c if c == "subject" else " " + c).to_csv(
        p, index=False), "missing column 'trial'"),
    (lambda d, p: p.write_bytes(d.to_csv(index=False).encode("utf-16-le")),
     "line 1: holds NUL bytes: not UTF-8 text"),
], ids=["padded-header", "utf16-without-bom"])
def test_a_table_the_detector_knows_gets_the_table_checks(cohort_csv, tmp_path, capsys, make,
                                                         text):
    """A table that only the importers' detector recognises (a header padded with spaces,
    UTF-16 without a byte order mark) was refused as 'already a gazeshare measurement
    table: nothing to import; pass it to gazeshare calibrate directly' - by calibrate."""
    bad = tmp_path / "bad.csv"
    make(pd.read_csv(cohort_csv), bad)
    assert main(["calibrate", str(bad), "-o", str(tmp_path / "out"), "--quiet"]) == 1
    err = capsys.readouterr().err.strip()
    assert text in err and str(bad) in err and "pass it to" not in err
    assert err.count("\n") == 0 and not (tmp_path / "out").exists()


def test_a_trial_in_two_tables_is_named_with_both_files(cohort_csv, tmp_path, capsys):
    """Two tables with a block column whose numbers one file reads as integers and the
    other as floats (a blank cell): block 1 is block 1.0, so the trials are the same and
    the message names both files (before: two blocks '1' and '1.0', every trial fitted
    twice, exit 0)."""
    d = pd.read_csv(cohort_csv).assign(block=1)
    d.to_csv(tmp_path / "a.csv", index=False)
    d.assign(block=[np.nan] + [1.0] * (len(d) - 1)).to_csv(tmp_path / "b.csv", index=False)
    assert main(["calibrate", str(tmp_path / "a.csv"), str(tmp_path / "b.csv"), "-o",
                 str(tmp_path / "out"), "--quiet"]) == 1
    err = capsys.readouterr().err.strip()
    assert f"b.csv: trial 1 of block '1' of subject 's0000' is already in {tmp_path / 'a.csv'}" \
        in err and err.count("\n") == 0 and not (tmp_path / "out").exists()


def test_bootstrap_count_is_bounded(cohort_csv, tmp_path, capsys):
    """--bootstrap 1000000000000 ran until killed (a hang); refused as a usage error."""
    with pytest.raises(SystemExit) as exc:
        main(["calibrate", str(cohort_csv), "--bootstrap", "1000000000000", "-o",
              str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and "argument --bootstrap: must be <= 100,000" in err
    assert not (tmp_path / "out").exists()
    with pytest.raises(SystemExit) as exc:  # one refit has no spread
        main(["calibrate", str(cohort_csv), "--bootstrap", "1", "-o", str(tmp_path / "out")])
    assert exc.value.code == 2 and "must be 0 (off) or at least 2" in capsys.readouterr().err


def test_usage_and_output_folder_errors(cohort_csv, tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["calibrate", str(cohort_csv), "--by", "everyone"])
    assert exc.value.code == 2
    capsys.readouterr()
    assert main(["calibrate", str(tmp_path / "missing.csv"), "-o", str(tmp_path / "o")]) == 1
    assert "no such file" in capsys.readouterr().err
    busy = tmp_path / "busy"
    busy.mkdir()
    (busy / "thesis.tex").write_text("precious")
    assert main(["calibrate", str(cohort_csv), "-o", str(busy), "--quiet"]) == 1
    assert "gazeshare did not write" in capsys.readouterr().err
    assert (busy / "thesis.tex").read_text() == "precious"
    assert main(["calibrate", str(cohort_csv), "--timing", "-o", str(tmp_path / "t"),
                 "--quiet"]) == 1
    assert "needs recordings" in capsys.readouterr().err


def test_failure_leaves_nothing_that_looks_complete(cohort_csv, tmp_path, monkeypatch):
    from gazeshare.fitting import _report, calibrate, write_calibration

    result = calibrate([cohort_csv], by="subject", pooling="none")

    def boom(*args, **kwargs):
        raise RuntimeError("disk full")

    monkeypatch.setattr(_report, "report_markdown", boom)
    out = tmp_path / "cal"
    with pytest.raises(RuntimeError, match="disk full"):
        write_calibration(result, out, figures=False)
    assert not out.exists() and not _leftovers(tmp_path)
    # a previous complete calibration survives a failed rewrite untouched
    monkeypatch.undo()
    write_calibration(result, out, figures=False)
    before = sorted(p.name for p in out.iterdir())
    monkeypatch.setattr(_report, "report_markdown", boom)
    with pytest.raises(RuntimeError):
        write_calibration(result, out, figures=False)
    assert sorted(p.name for p in out.iterdir()) == before and not _leftovers(tmp_path)


# --- real recordings from other tools, as they are (tests/data/importers, with licences) ---

REAL = "tests/data/importers"
REAL_INPUTS = [f"{REAL}/salient360/rawDataDyn1.csv", f"{REAL}/salient360/rawDataStatic1.csv",
               f"{REAL}/pupil_invisible_trampoline_01"]


@pytest.fixture(scope="module")
def real_calibration(tmp_path_factory):
    """`gazeshare calibrate` on the raw Salient360 files and the Pupil Invisible folder."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    out = tmp_path_factory.mktemp("real") / "cal"
    # every start position: the chain of quality flags and identification is tested on
    # all shifts (test_real_recordings_start_rule checks the default)
    args = ["calibrate", *(str(root / p) for p in REAL_INPUTS), "-o", str(out), "--quiet",
            "--all-starts"]
    code = main(args)
    return code, out, [root / p for p in REAL_INPUTS]


def test_real_recordings_calibrate_end_to_end(real_calibration):
    from gazeshare.importers import read_recordings

    code, out, inputs = real_calibration
    assert code == 0
    manifest = json.loads((out / "calibration.json").read_text())
    # the importer's own endpoint table, read independently: which trials have no
    # excluding flag (lost_samples, blink)
    _, ends, _ = read_recordings(inputs)
    flags = ends["quality"].str.split(";")
    clean = ~flags.apply(lambda f: bool({"lost_samples", "blink"} & set(f)))
    q = manifest["input"]["quality"]
    assert q["trials"] == len(ends) and q["excluded"] == int((~clean).sum())
    assert q["used"] >= 0.8 * int(clean.sum()) and q["used"] > 0.5 * len(ends)
    assert manifest["input"]["trials_used"] == q["used"]
    assert "endpoint table" in manifest["input"]["share_fit_from"]
    # eye + head only; the torso is folded into the head, and the report says so
    assert manifest["input"]["measured_joints"] == ["eye", "head"]
    assert manifest["input"]["torso_folded_into_head"] is True
    report = (out / "report.md").read_text()
    assert "folded into the head" in report and f"Importer trials: {len(ends)}" in report
    assert "Share fit from: the importer's endpoint table" in report
    st = manifest["input"]["starts"]
    assert st["all_starts"] is True and st["used"] == q["used"] and st["off_rest"] > 0
    assert f"{st['off_rest']} of them start away from rest" in report
    # one parameter file per recording; unidentified parameters marked so, with the prior
    units = set(manifest["units"])
    # the trampoline's few shifts were all made in blinks (left out): no unit of its own
    assert units == {"rawDataDyn1", "rawDataStatic1"}
    assert q["per_subject"]["pupil_invisible_trampoline_01"]["used"] == 0
    v = pd.read_csv(out / "validation.csv")
    for unit, rel in manifest["params"].items():
        pf = load_params(out / rel)
        unc = pf.uncertainty
        # torso parameters (b3, b4, beta): no torso measured
        assert unc["share.yaw_breakpoints_deg"]["identified"][2:] == [False, False], unit
        assert unc["share.beta"]["identified"] is False, unit
        assert pf.params.share.beta == 1.0 and pf.params.share.yaw_breakpoints_deg[2] == 50.0
        rows = v[v["unit"] == unit].set_index("parameter")
        assert (rows.loc[["b3_deg", "b4_deg", "beta"], "verdict"] == "not identified").all()
        assert "no torso measured" in rows.loc["b3_deg", "note"]
        assert pf.provenance["extra"]["torso_folded_into_head"] is True
        # every file says whether the paper's model describes its data
        gof = pf.provenance["goodness_of_fit"]
        assert gof["verdict"] in ("adequate", "inadequate")
        # validation.csv judges the paper's model; the file, the model it holds
        share = rows[rows["reference_source"] == "paper"]
        if pf.provenance["model_selection"]["selected"] == "paper":
            assert set(share["model_fit"]) == {gof["verdict"]}
        # timing is fitted by default from the recordings, with its own verdict
        timing = rows[rows["reference_source"] == "literature default"]
        assert len(timing) and set(timing["model_fit"]) <= {"adequate", "inadequate",
                                                           "not checked"}
        assert pf.provenance["extra"]["timing_goodness_of_fit"]["verdict"] == \
            timing["model_fit"].iloc[0]
        # a parameter that is not identified says why
        for p in rows.index:
            if not rows.loc[p, "identified"]:
                assert isinstance(rows.loc[p, "note"], str) and rows.loc[p, "note"], (unit, p)
    # the Salient360 recordings: where b1 is not identified, the reason is about this
    # recording's trials around its fit; alpha is identified where b1 is, and where b1 is
    # held, alpha is either identified or flagged as resting on the held values
    for unit in ("rawDataDyn1", "rawDataStatic1"):
        rows = v[v["unit"] == unit].set_index("parameter")
        if bool(rows.loc["b1_deg", "identified"]):
            assert bool(rows.loc["alpha", "identified"])
        elif not bool(rows.loc["alpha", "identified"]):
            note = rows.loc["alpha", "note"]
            assert "held" in note and ("b1_deg" in note or "b2_deg" in note), note
        assert int(rows.loc["b1_deg", "n_trials"]) >= 20
        if not bool(rows.loc["b1_deg", "identified"]):
            # too few trials past the fitted kink, none inside its ramp, or a flat direction.
            # A flat direction (rawDataStatic1's b1, 1 deg below b2: its Gauss-Newton
            # matrix is singular, smallest eigenvalue +-1e-17) has a standard error that is
            # rounding noise: NaN ("no curvature") or a huge finite one ("95% interval
            # wider than"), depending on the last bits of the solve (one ulp of the noise
            # weights flips the sign of its variance).
            note = rows.loc["b1_deg", "note"]
            assert any(w in note for w in ("beyond", "no trial between", "no curvature",
                                           "95% interval wider than")), note


def test_real_recordings_start_rule(capsys, tmp_path):
    """By default only shifts that start near rest are fitted: on the Salient360 free-viewing
    recording almost none does (the eye starts a median 16 deg off the headset's axis, and
    the head is usually still moving), and the report counts them."""
    from pathlib import Path

    from gazeshare.fitting._starts import start_filter
    from gazeshare.importers import read_recordings

    root = Path(__file__).resolve().parents[1]
    _, ends, _ = read_recordings([root / REAL_INPUTS[0]])
    kept, st = start_filter(ends)
    moving = ends["quality"].str.contains("moving_start")
    assert st["trials"] == len(ends) and st["off_rest"] >= moving.sum() > 0
    assert st["used"] == len(kept) < 0.2 * len(ends)
    eye = np.hypot(ends["eye_start_yaw_deg"], ends["eye_start_pitch_deg"])
    assert st["used"] == int(((eye <= 10) & ~moving).sum())
    # a threshold nobody would call rest keeps the still ones
    _, wide = start_filter(ends, max_start_deg=90.0)
    assert wide["used"] == int((~moving).sum())


def test_real_recordings_exclude_flags_option(tmp_path, capsys):
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    bad = main(["calibrate", str(root / REAL_INPUTS[0]), "--exclude-flags", "sneeze",
                "-o", str(tmp_path / "x"), "--quiet"])
    assert bad == 1
    err = capsys.readouterr().err.strip()
    assert "unknown quality flag 'sneeze'" in err and err.count("\n") == 0
    assert not (tmp_path / "x").exists()


def test_quality_filter_rule():
    from gazeshare.fitting import quality_filter

    ends = pd.DataFrame({"subject": ["a", "a", "a", "b", "a"], "trial": [0, 1, 2, 0, 3],
                         "quality": ["ok", "blink;head_unsettled", "eye_off_centre",
                                     "lost_samples", "locomotion"]})
    kept, q = quality_filter(ends)
    assert kept["trial"].tolist() == [0, 2] and set(kept["subject"]) == {"a"}
    assert q["used"] == 2 and q["excluded"] == 3 and q["subjects_without_trials"] == ["b"]
    assert q["excluded_by_flag"] == {"lost_samples": 1, "blink": 1, "locomotion": 1,
                                     "non_upright": 0}
    assert q["kept_flags"] == {"eye_off_centre": 1}
    kept, q = quality_filter(ends, ("eye_off_centre",))
    assert kept["trial"].tolist() == [0, 1, 0, 3] and q["excluded"] == 1
    assert quality_filter(ends.drop(columns="quality"))[1] == {}


def test_file_values_reproduce_the_file_residuals(cohort_csv, tmp_path):
    """What the file says is what was fitted: its values, put through the exact model
    (numpy, eq. 3-8) with nothing but the data, give the residuals the file reports."""
    import numpy as np

    from gazeshare.model import IMPORTANCE_SCALE, share_angles

    out = tmp_path / "cal"
    assert main(["calibrate", str(cohort_csv), "-o", str(out), "--quiet", "--no-figures"]) == 0
    manifest = json.loads((out / "calibration.json").read_text())
    data = pd.read_csv(cohort_csv)
    names = ("eye_yaw", "head_yaw", "torso_yaw", "eye_pitch", "head_pitch", "torso_pitch",
             "root_yaw")
    assert manifest["params"]
    for unit, rel in manifest["params"].items():
        pf = load_params(out / rel)
        d = data[data["subject"].astype(str) == unit]
        imp = d["importance"].map(IMPORTANCE_SCALE).to_numpy() if "importance" in d else 1.0
        a = share_angles(d["target_yaw_deg"].to_numpy(), d["target_pitch_deg"].to_numpy(),
                         pf.params, importance=imp)
        extra = pf.provenance["extra"]
        resid = []
        for n in names:
            col = f"{n}_deg"
            if col not in d or not d[col].notna().any():
                continue
            r = getattr(a, col).astype(float) - d[col].to_numpy(dtype=float)
            offset = -np.nanmean(r)
            assert offset == pytest.approx(extra["channel_offsets_deg"][n], abs=1e-9)
            resid.append(r + offset)
        resid = np.concatenate(resid)
        rms = float(np.sqrt(np.nanmean(resid ** 2)))
        assert rms == pytest.approx(pf.provenance["residual_rms_deg"], rel=1e-9, abs=1e-12)
        # a held parameter is exactly the prior it was held at
        share = pf.params.share
        values = [*share.yaw_breakpoints_deg, *share.pitch_breakpoints_deg, share.alpha,
                  share.beta]
        labels = ["b1_deg", "b2_deg", "b3_deg", "b4_deg", "c1_deg", "c2_deg", "alpha", "beta"]
        for p in extra["held_at_prior"]:
            assert p in extra["not_identified"]
            assert values[labels.index(p)] == pytest.approx(
                {"b1_deg": 15, "b2_deg": 30, "b3_deg": 50, "b4_deg": 130, "c1_deg": 10,
                 "c2_deg": 20, "alpha": 1, "beta": 1}[p]) or "group" in extra[
                     "not_identified"][p]


def test_synth_folder_truth_beside_fits(tmp_path, capsys):
    """A gazeshare synth folder carries its truth: calibrate writes truth.csv (names as in
    validation.csv and truth/cohort.csv), fits the timing from the folder's recordings by
    default, and --no-timing skips it."""
    folder = tmp_path / "cohort"
    assert main(["synth", "-o", str(folder), "--subjects", "3", "--trials", "48", "--rate",
                 "60", "--format", "csv", "--no-lab-formats", "--yaw-range=-150,150",
                 "--quiet"]) == 0
    out = tmp_path / "cal"
    assert main(["calibrate", str(folder), "-o", str(out), "--no-figures"]) == 0
    said = capsys.readouterr().out
    assert "against the truth:" in said and "timing against literature defaults" in said
    truth = pd.read_csv(out / "truth.csv")
    v = pd.read_csv(out / "validation.csv")
    names = set(pd.read_csv(folder / "truth" / "cohort.csv").columns)
    assert list(truth.columns) == ["unit", "group", "parameter", "truth", "fitted", "error",
                                   "ci95_low", "ci95_high", "identified", "covered"]
    assert {"b1_deg", "alpha", "head_latency_s", "root_latency_s", "t0_s"} <= \
        set(truth["parameter"]) <= set(v["parameter"]) & names
    row = truth.iloc[0]
    assert row["error"] == pytest.approx(row["fitted"] - row["truth"])
    shares = truth[truth["parameter"].isin(["b1_deg", "b2_deg", "alpha", "beta"])]
    assert shares["covered"].dropna().mean() >= 0.75
    # the root turns beyond b4: its timing is fitted, or the note says why not
    root = v[v["parameter"] == "root_latency_s"]
    assert (root["identified"] | root["note"].fillna("").str.len().gt(0)).all()
    assert set(v.loc[v["reference_source"] != "paper", "reference_source"]) == {
        "literature default"}
    report = (out / "report.md").read_text()
    assert "## Truth" in report and "literature default" in report
    assert main(["calibrate", str(folder), "-o", str(out), "--no-figures", "--no-timing",
                 "--quiet"]) == 0
    manifest = json.loads((out / "calibration.json").read_text())
    assert manifest["timing"] is False and manifest["timing_not_fitted"] == "skipped (--no-timing)"


def test_missing_joint_column_warns_once(cohort_csv, tmp_path, capsys):
    bad = tmp_path / "no_head_yaw.csv"
    pd.read_csv(cohort_csv).drop(columns=["head_yaw_deg"]).to_csv(bad, index=False)
    out = tmp_path / "o"
    assert main(["calibrate", str(bad), "-o", str(out), "--no-figures", "--quiet"]) == 0
    err = [ln for ln in capsys.readouterr().err.splitlines() if "warning" in ln]
    assert len(err) == 1 and "head_yaw_deg" in err[0]
    assert "head (pitch only)" in (out / "report.md").read_text()


def test_an_empty_joint_column_warns_as_empty(cohort_csv, tmp_path, capsys):
    """A column that is there but holds no value is said to be empty (not missing), once,
    with the channels the fit used."""
    bad = tmp_path / "empty_eye_yaw.csv"
    pd.read_csv(cohort_csv).assign(eye_yaw_deg=np.nan).to_csv(bad, index=False)
    assert main(["calibrate", str(bad), "-o", str(tmp_path / "o"), "--no-figures",
                 "--quiet"]) == 0
    err = [ln for ln in capsys.readouterr().err.splitlines() if "warning" in ln]
    assert len(err) == 1, err
    assert "columns without a value, fitted as not measured: eye_yaw_deg" in err[0]
