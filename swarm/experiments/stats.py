"""The two tests of the reports, as stated in them: Fisher's exact test (success counts) and the
Mann-Whitney U test (continuous metrics), both two-sided, both from scipy."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

__all__ = ["fisher_p", "mannwhitney_p", "stars"]


def fisher_p(success_a: int, n_a: int, success_b: int, n_b: int) -> float:
    """Two-sided Fisher exact p of the 2x2 table [[s_a, n_a - s_a], [s_b, n_b - s_b]]."""
    from scipy.stats import fisher_exact

    if n_a < 1 or n_b < 1:
        return math.nan
    return float(fisher_exact([[success_a, n_a - success_a], [success_b, n_b - success_b]], alternative="two-sided")[1])


def mannwhitney_p(a: Sequence[float], b: Sequence[float]) -> float:
    """Two-sided Mann-Whitney U p of two samples (NaNs dropped); NaN if either is empty."""
    from scipy.stats import mannwhitneyu

    a = np.asarray([v for v in a if v == v], float)
    b = np.asarray([v for v in b if v == v], float)
    if len(a) == 0 or len(b) == 0:
        return math.nan
    if np.all(a == a[0]) and np.all(b == a[0]):
        return 1.0  # identical constant samples: no evidence of a difference
    return float(mannwhitneyu(a, b, alternative="two-sided").pvalue)


def stars(p: float) -> str:
    if p != p:
        return ""
    return "***" if p < 0.001 else "**" if p < 0.01 else "*" if p < 0.05 else ""
