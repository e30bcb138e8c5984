"""``gazeshare validate PARAMS.json ...``: check parameter files, compare them with the paper.

Exit 0 when every file is valid (a table per file: field, file value, paper
value, 95% interval, identification); 1 when one is not (one line per bad file
on stderr); 2 on usage errors. ``--json`` prints the same as one JSON object.
"""

from __future__ import annotations

import json
import sys


def configure(parser) -> None:
    parser.add_argument("files", nargs="+", metavar="PARAMS.json", help="parameter file(s)")
    parser.add_argument("--json", action="store_true",
                        help="print machine-readable JSON on stdout instead of tables")


def run(args) -> int:
    from gazeshare.errors import InputError
    from gazeshare.model import load_params, paper_params
    from gazeshare.model._paramfile import SCHEMA_VERSION

    paper = paper_params()
    results = []
    for path in args.files:
        try:
            pf = load_params(path)
        except InputError as exc:
            print(f"gazeshare validate: error: {exc}", file=sys.stderr)
            results.append({"file": str(path), "valid": False, "error": str(exc)})
            continue
        results.append({"file": str(path), "valid": True, "schema_version": SCHEMA_VERSION,
                        "share_model": pf.params.share.model,
                        "fields": field_rows(pf, paper), "provenance": pf.provenance,
                        "reasons": _reasons(pf.provenance)})
        gof = pf.provenance.get("goodness_of_fit")
        if gof and gof.get("verdict") == "inadequate":
            print(f"gazeshare validate: {path}: the paper's model does not describe the data "
                  f"this file was fitted to (goodness_of_fit: inadequate)", file=sys.stderr)
    ok = all(r["valid"] for r in results)
    if args.json:
        text = json.dumps({"valid": ok, "results": results}, indent=2)
    else:
        text = "\n\n".join(format_result(r) for r in results if r["valid"])
    try:
        if text:
            print(text)
        sys.stdout.flush()
    except BrokenPipeError:  # ``gazeshare validate p.json | head``
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    return 0 if ok else 1


def _param_fields() -> dict:
    """Share parameter label -> its dotted field in the parameter file."""
    from gazeshare.fitting._layout import EYE_RANGE_PARAMETERS

    return {p.label: p.field for p in EYE_RANGE_PARAMETERS}


def _reasons(prov) -> dict:
    """Field -> why it is not identified, from the file's provenance (gazeshare calibrate)."""
    extra = prov.get("extra") or {}
    why = extra.get("not_identified") if isinstance(extra, dict) else None
    if not isinstance(why, dict):
        return {}
    fields = _param_fields()
    return {fields[k]: str(v) for k, v in why.items() if k in fields}


def field_rows(pf, paper) -> list:
    """One row per numeric value (vectors per element): value, paper value, std, CI, identified."""
    from gazeshare.model._paramfile import numeric_fields

    rows = []
    for path, leaf in numeric_fields().items():
        value, ref = _get(pf.params, path), _get(paper, path)
        entry = pf.uncertainty.get(path, {})
        ident = pf.identified(path)
        if leaf.shape:
            for i in range(leaf.shape[0]):
                rows.append(_row(f"{path}[{i}]", value[i], ref[i], entry, i, ident[i]))
        else:
            rows.append(_row(path, value, ref, entry, None, ident))
    return rows


def _row(name, value, ref, entry, i, identified) -> dict:
    def pick(key):
        v = entry.get(key)
        return v[i] if (v is not None and i is not None) else v

    return {"field": name, "value": float(value), "paper": float(ref), "std": pick("std"),
            "ci95_low": pick("ci95_low"), "ci95_high": pick("ci95_high"),
            "identified": bool(identified)}


def _get(params, path):
    obj = params
    for part in path.split("."):
        obj = obj[part] if isinstance(obj, dict) else getattr(obj, part)
    return obj


def reference_source(field: str) -> str:
    """What a field's reference value is: the paper's for the share model and the attention
    model, a literature default for the timing (the paper gives no timing numbers), as in
    ``validation.csv``'s ``reference_source``."""
    return "paper" if field.startswith(("share.", "attention.")) else "literature default"


def _g(x) -> str:
    return "-" if x is None else f"{x:.6g}"


def format_result(result: dict) -> str:
    prov = result["provenance"]
    lines = [f"{result['file']}: valid gazeshare.params (schema_version {result['schema_version']})"]
    summary = [f"written by gazeshare {prov['tool_version']} at {prov['created_utc']}"]
    counts = prov.get("counts") or {}
    if counts:
        summary.append(", ".join(f"{k} {v}" for k, v in counts.items()))
    if prov.get("residual_rms_deg") is not None:
        summary.append(f"residual RMS {prov['residual_rms_deg']:.4g} deg")
    solver = prov.get("solver")
    if solver:
        detail = []
        if solver.get("iterations") is not None:
            detail.append(f"{solver['iterations']} iterations")
        if solver.get("converged") is not None:
            detail.append("converged" if solver["converged"] else "NOT converged")
        summary.append(f"solver {solver['name']}" + (f" ({', '.join(detail)})" if detail else ""))
    lines.append("  " + "; ".join(summary))
    gof = prov.get("goodness_of_fit")
    if gof:
        verdict = gof["verdict"].upper() if gof["verdict"] == "inadequate" else gof["verdict"]
        lines.append(f"  model check: {verdict} (residual scale {_g(gof.get('residual_scale_deg'))} deg, noise "
                     f"{_g(gof.get('noise_deg'))} deg)"
                     + (f": {gof['reason']}" if gof.get("reason") else ""))
    lines.extend(_model_lines(result.get("share_model", "paper"), prov))
    for item in prov.get("inputs", []):
        lines.append(f"  input {item['path']} sha256 {item['sha256'][:16]}...")
    if prov.get("notes"):
        lines.append(f"  notes: {prov['notes']}")
    header = ("field", "file", "reference", "95% CI", "note")
    table = [header]
    for row in result["fields"]:
        ci = ("-" if row["ci95_low"] is None and row["ci95_high"] is None
              else f"[{_g(row['ci95_low'])}, {_g(row['ci95_high'])}]")
        note = [] if row["identified"] else ["not identified" + (
            f": {result['reasons'][row['field']]}" if row["field"] in result.get("reasons", {})
            else "")]
        ref = reference_source(row["field"])
        lo, hi = row["ci95_low"], row["ci95_high"]
        if row["identified"] and lo is not None and hi is not None:
            inside = lo <= row["paper"] <= hi
            note.append(f"{ref} inside 95% CI" if inside else f"differs from the {ref} "
                        "(outside 95% CI)")
        elif row["identified"] and row["value"] != row["paper"]:
            note.append(f"not the {ref}; no interval to compare")
        elif row["value"] == row["paper"] and ref != "paper":
            note.append(ref)
        table.append((row["field"], _g(row["value"]), _g(row["paper"]), ci, "; ".join(note)))
    widths = [max(len(r[c]) for r in table) for c in range(len(header))]
    for r in table:
        lines.append("  ".join(cell.ljust(w) if c in (0, 3, 4) else cell.rjust(w)
                               for c, (cell, w) in enumerate(zip(r, widths))).rstrip())
    return "\n".join(lines)


def _model_lines(model: str, prov: dict) -> list:
    """The share model of the file and, from a calibration, how the data chose it."""
    what = {"paper": "the paper's eq. 3-8",
            "eye_range": "eye-range model (start position, head gain, eye motor range; "
                         "eq. 3-8 at eye_start_gain = head_start_gain = 0, head_gain = 1, "
                         "eye_range_deg = 180)"}[model]
    lines = [f"  share model: {model} ({what})"]
    sel = prov.get("model_selection")
    if isinstance(sel, dict) and isinstance(sel.get("candidates"), dict):
        parts = []
        for name, c in sel["candidates"].items():
            if isinstance(c, dict):
                parts.append(f"{name} held-out residual scale "
                             f"{_g(c.get('heldout_scale_deg'))} deg")
        lines.append(f"  model selection: {'; '.join(parts)} (rule: {sel.get('rule', '-')})")
    return lines
