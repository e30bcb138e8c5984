"""The parameter layout table is the one description of the share parameter vector."""

import dataclasses

import numpy as np

from gazeshare.fitting import _layout as L
from gazeshare.model import ShareParams, paper_params


def test_every_share_field_is_a_row_and_the_paper_values_come_from_the_model():
    # every numeric share field is a row of the eye-range vector (the paper's eight and the
    # eye-range model's four); ``model`` names which of the two the file holds
    fields = {f.name for f in dataclasses.fields(ShareParams)} - {"model"}
    assert {p.path.split(".", 1)[1] for p in L.EYE_RANGE_PARAMETERS} == fields
    # the paper's eight rows, the weights on the eye-range model's wider fitted range
    assert [dataclasses.replace(p, domain=q.domain) for p, q in
            zip(L.EYE_RANGE_PARAMETERS, L.PARAMETERS)] == list(L.PARAMETERS)
    theta = L.paper_theta()
    assert L.share_params(theta, as_float=True) == paper_params().share
    assert len(set(L.PARAM_LABELS)) == L.N_PARAMS == len(theta)


def test_domains_slices_and_chains_follow_the_rows():
    assert L.CHAINS == ((0, 1, 2, 3), (4, 5))
    assert [L.partner(k) for k in range(6)] == [1, 0, 3, 2, 5, 4]
    x = np.array([[-1.0, 2.0, 3.0, 4.0, 5.0, 6.0, -0.02, 1.03]])
    lo, hi = L.clip_interval(x.copy(), x.copy())
    assert lo[0, 0] == 0.0 and hi[0, 0] == -1.0  # breakpoints: only the lower end at 0
    assert lo[0, 6] == hi[0, 6] == 0.0 and lo[0, 7] == hi[0, 7] == 1.0
    assert {p.label: p.field for p in L.PARAMETERS}["c2_deg"] == "share.pitch_breakpoints_deg[1]"
    assert np.all(L.HUMAN_RANGE[:, 0] < L.HUMAN_RANGE[:, 1])


def _statement_lines(fn):
    import ast

    lines = set()
    for node in ast.walk(fn):
        if isinstance(node, ast.stmt) and node is not fn:
            lines.add(node.lineno)
    return len(lines)


def test_no_function_in_fitting_is_longer_than_100_statement_lines():
    import ast
    from pathlib import Path

    import gazeshare.fitting

    long = []
    for path in sorted(Path(gazeshare.fitting.__file__).parent.glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = _statement_lines(node)
                if n > 100:
                    long.append(f"{path.name}:{node.name} {n}")
    assert not long, long


def test_fit_share_is_a_short_pipeline():
    import ast
    import inspect

    from gazeshare.fitting import _share_fit

    fn = ast.parse(inspect.getsource(_share_fit.fit_share)).body[0]
    assert _statement_lines(fn) <= 40
