"""The shared "did you mean" hint."""

from __future__ import annotations

from rvop_dist.suggest import did_you_mean


def test_closest_option_or_nothing():
    assert did_you_mean("batch_sise", ["lr", "batch_size", "gamma"]) == " (did you mean 'batch_size'?)"
    assert did_you_mean("zzz", ["lr", "batch_size"]) == ""


def test_several_matches_best_first():
    assert did_you_mean("6-44", ["2-4", "6-4", "6-3"], n=2, cutoff=0.5) == " (did you mean '6-4', '6-3'?)"


def test_ignore_case_keeps_the_option_spelling():
    assert did_you_mean("n", ["N", "r", "obstacles"], ignore_case=True) == " (did you mean 'N'?)"
    assert did_you_mean("n", ["N", "r"]) == ""  # case matters by default
