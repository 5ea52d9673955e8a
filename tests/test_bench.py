"""The benchmarks' round logic: fewer rounds where the figures have settled, a bounded count where not."""

import itertools

from scale_render.bench import interleaved_rounds, relative_spread


def test_relative_spread_is_the_interquartile_range_over_the_median():
    assert relative_spread([10.0] * 7) == 0.0
    assert (
        relative_spread([8.0, 9.0, 10.0, 11.0, 12.0, 100.0, 1.0, 10.0]) == (12.0 - 9.0) / 10.0
    )  # sorted: 1 8 [9] 10 [10] 11 [12] 100


def test_steady_figures_stop_after_the_minimum_rounds():
    calls = itertools.count()
    rounds = interleaved_rounds({"ours": lambda: 10.0, "other": lambda: float(next(calls))}, min_rounds=5)
    assert len(rounds["ours"]) == 5 and rounds["other"] == [0.0, 1.0, 2.0, 3.0, 4.0]


def test_noisy_figures_run_to_the_maximum_and_no_further():
    noisy = itertools.cycle([5.0, 15.0, 9.0, 30.0])
    rounds = interleaved_rounds({"ours": lambda: next(noisy)}, min_rounds=3, max_rounds=9, budget_s=1e9)
    assert len(rounds["ours"]) == 9


def test_a_spent_time_budget_ends_noisy_rounds_after_the_minimum():
    noisy = itertools.cycle([5.0, 15.0, 9.0, 30.0])
    rounds = interleaved_rounds({"ours": lambda: next(noisy)}, min_rounds=4, max_rounds=50, budget_s=0.0)
    assert len(rounds["ours"]) == 4
