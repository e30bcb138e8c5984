"""Student t and chi-square quantiles and tail probabilities from :mod:`scipy.special`.

The same special functions ``scipy.stats.t`` and ``scipy.stats.chi2`` evaluate
(``t.ppf`` is ``stdtrit``, ``t.sf`` is ``stdtr`` at ``-x``, ``chi2.ppf`` is
``2 gammaincinv(df / 2, q)``), so the values are bit-identical, without importing
``scipy.stats`` (about a second on a 2-core machine: it builds every distribution's
docstring), which a ``gazeshare calibrate`` of a small study otherwise spends on
three quantiles. For ``df >= 1`` and ``0 < q < 1``, as used here.
"""

from __future__ import annotations


def t_ppf(q, df):
    """``scipy.stats.t.ppf(q, df)``."""
    from scipy import special

    return special.stdtrit(df, q)


def t_sf(x, df):
    """``scipy.stats.t.sf(x, df)``."""
    from scipy import special

    return special.stdtr(df, -x)


def chi2_ppf(q, df):
    """``scipy.stats.chi2.ppf(q, df)``."""
    from scipy import special

    return 2 * special.gammaincinv(df / 2, q)
