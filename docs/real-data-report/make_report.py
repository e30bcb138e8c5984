"""Regenerate this folder from the product: ``gazeshare import`` and ``gazeshare calibrate``
on every real recording of tests/data/importers (copies of the shared data folder, with
their licences), one file at a time, then ``summary.md`` from what they wrote.

Run from the repository root: ``python docs/real-data-report/make_report.py``.
Writes, per recording NAME:

- ``imports/NAME.import.json`` and ``imports/NAME.endpoints.csv``: exactly what
  ``gazeshare import FILE -o NAME.csv`` writes beside its recording table (the
  recording table itself, one row per sample, is not kept here);
- ``imports/NAME.import.txt``: its summary lines (stderr);
- ``calibration/NAME/``: exactly what ``gazeshare calibrate FILE -o ...`` writes, or
  ``calibration/NAME.txt`` with its one-line refusal when nothing is left to calibrate;

and ``summary.md`` (generated: per file, shifts found, used and left out with reasons,
what is identified, the goodness-of-fit verdict, and the literature's ranges).
README.md is written by hand from these.
"""

from __future__ import annotations

import contextlib
import io
import json
import shutil
import sys
import tempfile
from pathlib import Path

import pandas as pd

from gazeshare.cli.main import main

ROOT = Path(__file__).resolve().parents[2]
OUT = Path(__file__).resolve().parent
DATA = Path("tests/data/importers")
INPUTS = {
    "bandai2_walk-turn-left_exhausted_038": DATA / "bvh" / "bandai2_walk-turn-left_exhausted_038.bvh",
    "bandai2_walk-turn-right_exhausted_027": DATA / "bvh" / "bandai2_walk-turn-right_exhausted_027.bvh",
    "cmu_12_01_walk": DATA / "bvh" / "cmu_12_01_walk.bvh",
    "pupil_invisible_trampoline_01": DATA / "pupil_invisible_trampoline_01",
    "rawDataDyn1": DATA / "salient360" / "rawDataDyn1.csv",
    "rawDataStatic1": DATA / "salient360" / "rawDataStatic1.csv",
}
# what the literature says, per parameter (sources named in README.md)
PUBLISHED = {
    "b1_deg": "eye-only range about 10-20 deg (Stahl 1999)",
    "b2_deg": "no head contribution below about 20 deg with centred eyes (Freedman & Sparks "
              "1997)",
    "alpha": "1 below b1 (eye only); the head's share grows with amplitude",
    "T0_s": "head-after-eye latency 20-100 ms (Guitton & Volle 1987)",
}


def _run(argv):
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(err):
        try:
            code = main(argv)
        except SystemExit as exc:  # --help
            code = exc.code or 0
    return code, err.getvalue()


def _cell(row):
    if not bool(row["identified"]):
        return "not identified"
    return f"**{row['fitted']:.3g}** [{row['ci95_low']:.3g}, {row['ci95_high']:.3g}]"


def _import_section(name, side, ends, text):
    s = side["sources"][0]
    u = s.get("segmentation_used") or {}
    lines = [f"## {name}", "", f"`{INPUTS[name]}`: {s['format']}, {s['duration_s']:.1f} s, "
             f"head {'on torso' if s['head_reference'] == 'torso' else 'in world (no torso)'}.",
             ""]
    gone = u.get("left_out") or {}
    lines.append(
        f"- Segmentation: {u.get('shifts_detected', 0)} movements detected, "
        f"{len(ends)} trials written"
        + (", left out: " + ", ".join(f"{v} {k.replace('_', ' ')}" for k, v in gone.items())
           if gone else "")
        + f". Thresholds used {u.get('onset_speed_deg_s', 0):.0f}/"
          f"{u.get('offset_speed_deg_s', 0):.0f} deg/s (noise {u.get('noise_speed_deg_s', 0):.1f}"
          " deg/s)"
        + (f"; walking in {100 * u['walking_fraction']:.0f}% of the recording, smoothed over a "
           f"{u['stride_s']:.2f} s stride ({u['stride_source']})" if u.get("stride_s") else "")
        + ".")
    if len(ends):
        flags = {}
        for q in ends["quality"].astype(str):
            for f in q.split(";"):
                flags[f] = flags.get(f, 0) + 1
        lines.append("- Quality flags of the trials: " + ", ".join(
            f"`{k}` {v}" for k, v in sorted(flags.items(), key=lambda kv: -kv[1])) + ".")
        big = ends["target_yaw_deg"].abs()
        lines.append(f"- Largest |target yaw| {big.max():.1f} deg; |target pitch| at most "
                     f"{ends['target_pitch_deg'].abs().max():.1f} deg.")
    lat = u.get("head_latency_s") or {}
    if lat.get("n"):
        lines.append(f"- Head movement onset minus eye movement onset: median "
                     f"{lat['median'] * 1000:+.0f} ms (quartiles {lat['iqr'][0] * 1000:+.0f} to "
                     f"{lat['iqr'][1] * 1000:+.0f} ms, {lat['n']} shifts with both onsets).")
    a = s["alignment"] or {}
    lines.append(f"- Clocks: {a.get('residual_method', '')}"
                 + (f", residual offset {a['residual_lag_s'] * 1000:+.0f} ms"
                    if a.get("residual_lag_s") not in (None, 0.0) else "") + ".")
    lines.append("- Importer summary: `" + " / ".join(
        ln.strip() for ln in text.strip().splitlines() if not ln.startswith("wrote")) + "`")
    return lines


def _runs():
    """The calibrations per file: the defaults, and, where calibrate has the start-position
    rule, the same with every start kept (to show what the rule leaves out)."""
    code, text = _run(["calibrate", "--help"])
    runs = {"calibration": []}
    if "--all-starts" in text:
        runs["calibration-all-starts"] = ["--all-starts"]
    return runs


def _calibration_section(name, folder, refusal, sub="calibration"):
    if refusal is not None:
        return ["- Calibration: refused: `" + refusal.strip().removeprefix(
            "gazeshare calibrate: error: ") + "`", ""]
    manifest = json.loads((folder / "calibration.json").read_text())
    q = manifest["input"].get("quality") or {}
    out = [f"- Calibration (`{sub}/{name}/`): {q.get('used', '?')} of "
           f"{q.get('trials', '?')} trials pass the quality flags; left out by flag: "
           + (", ".join(f"{k} {v}" for k, v in (q.get("excluded_by_flag") or {}).items() if v)
              or "none") + f"; joints measured: {', '.join(manifest['input']['measured_joints'])}."]
    st = manifest["input"].get("starts")
    if st:
        why = ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in
                        (st.get("left_out_by_reason") or {}).items() if v)
        if st.get("all_starts"):
            out.append(f"- Start-position rule off (`--all-starts`): all {st.get('trials')} kept"
                       + (f" ({st.get('off_rest')} of them start away from rest)"
                          if st.get("off_rest") is not None else "") + ".")
        else:
            out.append(f"- Start-position rule ({st.get('rule', '')}): {st.get('used')} of "
                       f"{st.get('trials')} start near rest" + (f"; left out: {why}" if why else "")
                       + ".")
    out.append(f"- Trials in the fit: {manifest['input'].get('trials_used')}.")
    for rel in manifest.get("params", {}).values():
        pf = json.loads((folder / rel).read_text())
        g = (pf.get("provenance") or {}).get("goodness_of_fit")
        if g:
            out.append(f"- Goodness of fit: **{g.get('verdict', '?')}**"
                       + "".join(f", {k} {v:.3g}" for k, v in g.items()
                                 if isinstance(v, (int, float)) and not isinstance(v, bool))
                       + ".")
    v = pd.read_csv(folder / "validation.csv")
    if "model_fit" in v.columns:
        fits = sorted({str(x) for x in v["model_fit"].dropna()})
        notes = sorted({str(x) for x in v.get("note", pd.Series(dtype=str)).dropna() if str(x)})
        out.append(f"- Model fit (validation.csv): {', '.join(fits) or 'n/a'}"
                   + (f" ({'; '.join(notes)})" if notes else "") + ".")
    out += ["", "| parameter | reference | fitted [95% interval] | verdict | literature |",
            "|---|---|---|---|---|"]
    ref = "reference" if "reference" in v.columns else "paper"  # folders written before
    for _, row in v.iterrows():
        out.append(f"| {row['parameter']} | {row[ref]:g} | {_cell(row)} | "
                   f"{row.get('verdict', '')} | {PUBLISHED.get(row['parameter'], '')} |")
    return out + [""]


def run() -> int:
    import os

    os.chdir(ROOT)  # inputs named relative to the repository in the provenance
    for sub in ("imports", *_runs()):
        shutil.rmtree(OUT / sub, ignore_errors=True)
        (OUT / sub).mkdir()
    shutil.rmtree(OUT / "calibration-centred-eyes", ignore_errors=True)
    (OUT / "comparison.md").unlink(missing_ok=True)
    lines = ["# Real recordings, file by file (generated by make_report.py)", "",
             "Each file alone through `gazeshare import FILE -o NAME.csv` and `gazeshare "
             "calibrate FILE -o calibration/NAME` with their defaults (trials flagged "
             "`lost_samples`, `blink`, `locomotion` or `non_upright` are left out of the "
             "calibration and counted).", ""]
    with tempfile.TemporaryDirectory() as tmp:
        for name, path in INPUTS.items():
            code, text = _run(["import", str(path), "-o", f"{tmp}/{name}.csv"])
            (OUT / "imports" / f"{name}.import.txt").write_text(text)
            if code == 0:
                side = json.loads(Path(f"{tmp}/{name}.import.json").read_text())
                shutil.copy(f"{tmp}/{name}.import.json", OUT / "imports")
                shutil.copy(f"{tmp}/{name}.endpoints.csv", OUT / "imports")
                ends = pd.read_csv(f"{tmp}/{name}.endpoints.csv")
                lines += _import_section(name, side, ends, text)
            else:
                lines += [f"## {name}", "", f"`{path}`", "",
                          "- Import: `" + text.strip().removeprefix(
                              "gazeshare import: error: ") + "`"]
            for sub, extra in _runs().items():
                folder = OUT / sub / name
                code, text = _run(["calibrate", str(path), "-o",
                                   str(folder.relative_to(ROOT)), "--quiet", *extra])
                refusal = None
                if code != 0:
                    refusal = text.strip().splitlines()[-1] if text.strip() else f"exit {code}"
                    (OUT / sub / f"{name}.txt").write_text(text)
                if extra:
                    lines.append(f"- With `{' '.join(extra)}` (`{sub}/`):")
                lines += _calibration_section(name, folder, refusal, sub)
    (OUT / "summary.md").write_text("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(run())
