"""The benchmark report's arithmetic (`benchmarks.loop_report`) on made-up figures: what a target's
verdict is computed from. Nothing is timed here."""

from __future__ import annotations

import statistics

import pytest

from benchmarks.loop_report import TARGETS, evaluate, paired_ratios


def _fig(steps: int, seconds: list[float], cpu: list[float] | None = None) -> dict[str, object]:
    med = statistics.median(seconds)
    fig: dict[str, object] = {"steps": steps, "seconds": seconds, "us_per_step": 1e6 * med / steps}
    if cpu is not None:
        fig["cpu_seconds"] = cpu
    return fig


def test_paired_ratios_are_per_round_and_per_step() -> None:
    # round by round: (8/4)/(1/1) = 2, (4/4)/(2/1) = 0.5, (12/4)/(3/1) = 1
    figures = {"big": _fig(4, [8.0, 4.0, 12.0]), "small": _fig(1, [1.0, 2.0, 3.0])}
    assert paired_ratios(figures, "big", "small") == pytest.approx([2.0, 0.5, 1.0])
    assert paired_ratios(figures, "big", "missing") == []


def test_paired_target_takes_the_median_of_the_rounds_not_the_ratio_of_medians() -> None:
    target = next(t for t in TARGETS if t.key == "lockstep_256_vs_64")
    assert target.paired
    # the load moves between rounds: four rounds pair 256 runs at 0.99 times the 64 runs' cost, one a
    # slow 64-run repetition with a fast 256-run one; the medians' ratio (0.66) mixes the rounds
    small = [1.0, 1.0, 1.5, 1.5, 1.5]
    big = [4 * 0.99 * x for x in small[:4]] + [4 * 0.99 * 1.0]
    figures = {target.num: _fig(4 * 1000, big, cpu=big), target.den: _fig(1000, small, cpu=small)}
    out = evaluate(target, figures)
    assert out["ratio"] == pytest.approx(0.99)
    assert out["verdict"] == "met"
    medians = statistics.median(big) / 4 / statistics.median(small)
    assert out["paired"]["ratio_of_medians"] == pytest.approx(medians)
    assert out["paired"]["ratio_of_medians"] == pytest.approx(0.66)
    assert out["paired"]["cpu_median"] == pytest.approx(0.99)
    assert out["paired"]["rounds_meeting"] == 5
    figures[target.num]["seconds"] = [4 * 1.03 * x for x in small]  # beyond the 2 % of equal costs
    slower = evaluate(target, figures)
    assert slower["verdict"] == "MISSED" and slower["paired"]["rounds_meeting"] == 0


def test_unpaired_target_is_the_ratio_of_medians() -> None:
    target = next(t for t in TARGETS if t.key == "ours_vs_plain_fmpy")
    figures = {target.num: _fig(1000, [0.02, 0.03, 0.025]), target.den: _fig(1000, [0.001, 0.002, 0.001])}
    out = evaluate(target, figures)
    assert out["ratio"] == pytest.approx(25.0)
    assert out["verdict"] == "met" and "paired" not in out


@pytest.mark.parametrize("n", [5, 6, 9, 15, 40])
def test_median_interval_is_the_order_statistics_binomial_tails_give(n: int) -> None:
    from scipy.stats import binom

    from benchmarks.loop_report import median_interval

    values = [float(v) for v in range(n, 0, -1)]  # any order
    # the reference: the largest k with P(X <= k - 1) <= 2.5 %, X ~ Binomial(n, 1/2)
    ks = [k for k in range(1, n + 1) if binom.cdf(k - 1, n, 0.5) <= 0.025]
    expected = [float(max(ks)), float(n + 1 - max(ks))] if ks else None
    assert median_interval(values) == expected
    if expected:  # its coverage is at least 95 %
        k = int(expected[0])
        assert 1.0 - 2.0 * binom.cdf(k - 1, n, 0.5) >= 0.95
