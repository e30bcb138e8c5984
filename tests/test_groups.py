"""Group statistics (population mean, between-subject SD, differences) and the start rule.

The statistics are checked against scipy's references and by simulation; a small set of
synthetic cohorts (160 trials per subject, one batched fit) checks the whole chain:
population-mean coverage and false-positive rate without an age effect, recovery of a
known one. The full measurement is benchmarks/bench_groups.py.
"""

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from gazeshare.fitting._groups import holm, random_effects, welch_difference
from gazeshare.fitting._starts import start_filter


def test_welch_difference_matches_scipy():
    rng = np.random.default_rng(0)
    a = rng.normal(10, 2, 5)
    b = rng.normal(12, 4, 3)
    ra = random_effects(a, np.full(5, 0.3))
    rb = random_effects(b, np.full(3, 0.5))
    d, lo, hi, df, t, p = welch_difference(ra, rb)
    ref = stats.ttest_ind(a, b, equal_var=False)
    assert d == pytest.approx(a.mean() - b.mean())
    assert t == pytest.approx(ref.statistic) and p == pytest.approx(ref.pvalue)
    # the population-mean interval is the ordinary t interval
    lo_a, hi_a = ra.interval()
    h = stats.t.ppf(0.975, 4) * a.std(ddof=1) / np.sqrt(5)
    assert (lo_a, hi_a) == pytest.approx((a.mean() - h, a.mean() + h))


def test_reml_separates_within_from_between():
    # equal within-subject variances: REML tau^2 = max(0, sample variance - v)
    y = np.array([1.0, 3.0, 2.0, 6.0])
    re = random_effects(y, np.full(4, 0.5))
    assert re.tau2 == pytest.approx(max(0.0, np.var(y, ddof=1) - 0.25), rel=1e-6)
    assert re.tau2_low < re.tau2 < re.tau2_high
    assert re.within_se_rms == pytest.approx(0.5)
    # spread no larger than the measurement error: no between-subject variance
    re0 = random_effects(np.array([1.0, 2.0, 0.5]), np.full(3, 1.0))
    assert re0.tau2 == 0.0 and re0.tau2_low == 0.0 and re0.tau2_high > 0.0
    # one subject: a mean, no interval
    assert np.isnan(random_effects([2.0], [0.1]).interval()[0])


def test_holm():
    got = holm([0.01, 0.04, 0.03, np.nan, 0.005])
    assert got[:3] == pytest.approx([0.03, 0.06, 0.06])
    assert np.isnan(got[3]) and got[4] == pytest.approx(0.02)


@pytest.mark.parametrize("k", [2, 5])
def test_small_group_intervals_cover_and_tests_hold_level(k):
    # subject estimates = population mean + between-subject spread + own error
    rng = np.random.default_rng(k)
    covered = rejected = 0
    n = 300
    for _ in range(n):
        groups = []
        for _g in range(2):
            se = rng.uniform(0.1, 1.5, k)
            groups.append(random_effects(10 + rng.normal(0, 1.0, k) + se * rng.normal(size=k),
                                         se))
        lo, hi = groups[0].interval()
        covered += lo <= 10 <= hi
        rejected += welch_difference(*groups)[5] < 0.05
    assert 0.92 <= covered / n <= 0.98
    assert rejected / n <= 0.06
    # the old rule, mean +- 1.96 sd / sqrt(n), would not cover with 2 subjects
    if k == 2:
        y = 10 + rng.normal(0, 1.0, (2000, 2))
        half = 1.96 * y.std(axis=1, ddof=1) / np.sqrt(2)
        assert np.mean(np.abs(y.mean(axis=1) - 10) <= half) < 0.8


# ---------------------------------------------------------------------------
# Start position.

def _starts_table():
    return pd.DataFrame({
        "subject": ["a"] * 5 + ["b"],
        "trial": [0, 1, 2, 3, 4, 0],
        "eye_start_yaw_deg": [1.0, 12.0, 0.0, np.nan, 3.0, 20.0],
        "eye_start_pitch_deg": [0.0, 0.0, 9.0, np.nan, 0.0, 0.0],
        "head_start_yaw_deg": [2.0, 0.0, 0.0, np.nan, 15.0, np.nan],
        "quality": ["ok", "eye_off_centre", "moving_start", "ok", "ok", "ok"],
    })


def test_start_rule_counts_each_reason():
    kept, s = start_filter(_starts_table())
    # trial 2: eye (0, 9) is inside 10 deg but the body was moving; trial 3 has no start
    assert kept["trial"].tolist() == [0, 3]
    assert s["trials"] == 6 and s["used"] == 2 and s["left_out"] == 4
    assert s["left_out_by_reason"] == {"eye_off_centre": 2, "head_off_torso": 1,
                                       "moving_start": 1}
    assert s["unknown_start"] == 1 and s["subjects_without_trials"] == ["b"]
    kept, s = start_filter(_starts_table(), max_start_deg=25.0)
    assert kept["trial"].tolist() == [0, 1, 3, 4, 0]
    kept, s = start_filter(_starts_table(), all_starts=True)
    assert len(kept) == 6 and s["used"] == 6 and s["off_rest"] == 4


def test_start_rule_on_recordings_and_tables_without_starts():
    t = _starts_table()
    rec = t.loc[t.index.repeat(3)].assign(time_s=np.tile([0.0, 0.1, 0.2], len(t)))
    kept, s = start_filter(rec)
    assert s["trials"] == 6 and s["used"] == 2 and len(kept) == 6
    plain = t.drop(columns=["eye_start_yaw_deg", "eye_start_pitch_deg",
                            "head_start_yaw_deg"])
    same, s = start_filter(plain)
    assert s == {} and same is plain


# ---------------------------------------------------------------------------
# The whole chain on synthetic cohorts (one batched, unpooled fit of all subjects).

N_NULL, N_EFFECT = 24, 12


@pytest.fixture(scope="module")
def cohorts():
    from gazeshare.data_synthetic import AgeGroup, LabFormats, Population, sample_cohort
    from gazeshare.data_synthetic import _seeding
    from gazeshare.data_synthetic._population import draw_subjects
    from gazeshare.fitting import check_table, fit_share

    # a narrow eye-only range across subjects, so 4 subjects per group can show an effect
    pop = Population(b1_sd_deg=1.0, b1_per_propensity_deg=0.0)
    young = AgeGroup("younger", (20.0, 40.0))
    designs = {"null": (young, AgeGroup("older", (60.0, 80.0))),
               "effect": (young, AgeGroup("older", (60.0, 80.0), eye_only_shift_deg=-5.0))}
    truth = {}
    for kind, groups in designs.items():
        for g in groups:
            s = draw_subjects(_seeding.seed_entropy(5), 20_000,
                              Population(groups=(g,), b1_sd_deg=1.0, b1_per_propensity_deg=0.0))
            truth[(kind, g.name)] = np.column_stack(
                [s.yaw_breakpoints_deg, s.pitch_breakpoints_deg, s.alpha, s.beta]).mean(axis=0)
    frames = []
    for kind, n_cohorts, n_subj in (("null", N_NULL, 4), ("effect", N_EFFECT, 8)):
        for c in range(n_cohorts):
            e = sample_cohort(100 * (kind == "effect") + c, n_subj, 160, endpoints_only=True,
                              population=pop, age_groups=designs[kind],
                              lab=LabFormats(subjects=0)).endpoints
            frames.append(e.assign(subject=[f"{kind}-{c}-{s}" for s in e["subject"]],
                                   group=e["group"].astype(str)))
    clean, info = check_table(pd.concat(frames, ignore_index=True), "cohorts", csv=False)
    return fit_share(clean, info=info, by="subject", pooling="none"), truth


def _cohort_stats(fit, prefix):
    import dataclasses

    from gazeshare.fitting._groups import group_statistics

    idx = [i for i, u in enumerate(fit.ids) if u.startswith(prefix + "-")]
    ids = [fit.ids[i] for i in idx]
    sub = dataclasses.replace(fit, ids=ids, theta=fit.theta[idx], std=fit.std[idx],
                              identified=fit.identified[idx], converged=fit.converged[idx],
                              failed=None if fit.failed is None else fit.failed[idx],
                              group_of={u: fit.group_of[u] for u in ids},
                              endpoints=fit.endpoints[fit.endpoints["subject"].isin(ids)])
    return group_statistics(sub)


def test_null_cohorts_cover_and_rarely_differ(cohorts):
    fit, truth = cohorts
    covered, differs = [], []
    for c in range(N_NULL):
        st = _cohort_stats(fit, f"null-{c}")
        for _, r in st.groups.iterrows():
            k = list(st.groups["parameter"].unique()).index(r["parameter"])
            if r["n_subjects"] >= 2:
                covered.append(r["ci95_low"] <= truth[("null", r["group"])][k] <= r["ci95_high"])
        assert st.differences["group"].iloc[0] == "older - younger"
        differs += list(st.differences["p_value"].dropna() < 0.05)
    # 2 subjects per group: t with 1 df; the old 1.96 sd / sqrt(n) rule covered ~0.7
    assert len(covered) >= 300 and 0.88 <= np.mean(covered) <= 0.995
    assert len(differs) >= 120 and np.mean(differs) <= 0.10


def test_known_age_effect_is_recovered(cohorts):
    fit, truth = cohorts
    true = truth[("effect", "older")][0] - truth[("effect", "younger")][0]
    assert true == pytest.approx(-5.0, abs=0.1)
    est, cov, found = [], [], []
    for c in range(N_EFFECT):
        d = _cohort_stats(fit, f"effect-{c}").differences.set_index("parameter").loc["b1_deg"]
        est.append(d["difference"])
        cov.append(d["ci95_low"] <= true <= d["ci95_high"])
        found.append(d["verdict"] == "differs")
    assert abs(np.mean(est) - true) < 0.6
    assert np.mean(cov) >= 0.8 and np.mean(found) >= 0.75


def test_quantiles_equal_scipy_stats():
    """fitting._quantiles (no scipy.stats import) gives scipy.stats' values bit for bit."""
    from scipy import stats

    from gazeshare.fitting._quantiles import chi2_ppf, t_ppf, t_sf

    for df in [1, 2, 3, 7, 19, 1.37, 4.5, 63.2, 250.0]:
        for q in (0.025, 0.5 + 0.95 / 2, 0.999):
            assert t_ppf(q, df) == stats.t.ppf(q, df)
            assert chi2_ppf(q, df) == stats.chi2.ppf(q, df)
        for x in (0.0, 0.3, 2.1, 8.0):
            assert t_sf(x, df) == stats.t.sf(x, df)
    q = np.array([1, 2, 5])
    assert np.array_equal(chi2_ppf(0.999, q), stats.chi2.ppf(0.999, q))
