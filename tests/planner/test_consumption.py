"""The consumption estimate: a weighted prior that a few seconds cannot overturn, but a sortie can."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner import consumption as cons
from planner.consumption import ConsumptionPrior

SETTINGS = settings(max_examples=200, deadline=None, derandomize=True)
scales = st.floats(0.5, 5.0)
weights = st.floats(0.0, 20.0)
energies = st.floats(0.0, 50.0)


@SETTINGS
@given(scales, weights, st.one_of(st.none(), st.floats(-5.0, 100.0)), energies)
def test_the_scale_stays_within_its_bounds(scale, weight, observed, modelled):
    est = cons.estimate(ConsumptionPrior(scale, weight), observed, modelled)
    lo, hi = cons.SCALE_BOUNDS
    assert lo <= est.scale <= hi
    assert est.weight_wh >= weight


@SETTINGS
@given(scales, st.floats(0.01, 20.0), energies, energies, energies)
def test_more_observed_energy_never_lowers_the_scale(scale, weight, a, b, modelled):
    prior = ConsumptionPrior(scale, weight)
    low, high = sorted((a, b))
    assert cons.estimate(prior, low, modelled).scale <= cons.estimate(prior, high, modelled).scale


@SETTINGS
@given(scales, st.floats(0.01, 5.0), st.floats(0.6, 4.0))
def test_a_long_sortie_converges_to_what_the_battery_says(scale, weight, ratio):
    prior = ConsumptionPrior(scale, weight)
    modelled = 1000.0 * weight
    est = cons.estimate(prior, ratio * modelled, modelled)
    assert est.scale == pytest.approx(ratio, abs=0.01 * max(scale, ratio))


@SETTINGS
@given(scales, weights, energies)
def test_a_silent_battery_leaves_the_prior_as_it_is(scale, weight, modelled):
    est = cons.estimate(ConsumptionPrior(scale, weight), None, modelled)
    assert (est.scale, est.weight_wh, est.ratio) == (scale, weight, None)


@pytest.mark.parametrize("observed_wh, modelled_wh, expected_scale", [
    # PX4 SIH's battery in the first ~25 s of a sortie: it drains linearly in armed time,
    # also on the ground, and read ×2.03 against the model (5 Wh pack, prior ×1 at 0.5 Wh).
    (1.30, 0.64, 1.58),
    (0.00, 0.00, 1.00),  # armed, nothing flown yet, nothing drawn
    (0.50, 0.00, 2.00),  # the ground draw before take-off counts, against the prior's weight
    (3.00, 1.50, 1.75),  # a 2× pack after 60 % of its energy
    (1.65, 1.50, 1.075),  # a sortie that drew 10 % more than modelled, pulled towards ×1
])
def test_a_five_wh_pack_from_the_initial_prior(observed_wh, modelled_wh, expected_scale):
    est = cons.estimate(cons.initial_prior(5.0), observed_wh, modelled_wh)
    assert est.scale == pytest.approx(expected_scale, abs=0.005)
    assert est.weight_wh == pytest.approx(0.5 + modelled_wh)


def test_the_prior_carried_across_landings_is_capped_at_one_pack():
    est = cons.estimate(ConsumptionPrior(1.2, 4.0), 4.0, 4.0)
    nxt = cons.next_prior(est, capacity_wh=5.0)
    assert nxt.scale == pytest.approx(est.scale)
    assert nxt.weight_wh == 5.0  # 8 Wh of evidence, capped at the 5 Wh pack
    light = cons.next_prior(cons.estimate(ConsumptionPrior(1.0, 0.5), 1.0, 1.0), 5.0)
    assert light.weight_wh == pytest.approx(1.5)


@pytest.mark.parametrize("weight, expected", [(None, 0.5), (2.0, 2.0), (99.0, 5.0), (-1.0, 0.0)])
def test_a_saved_prior_reads_back_with_a_sane_weight(weight, expected):
    prior = cons.saved_prior(9.0, weight, capacity_wh=5.0)
    assert prior.scale == cons.SCALE_BOUNDS[1]
    assert prior.weight_wh == expected


@pytest.mark.parametrize("start, lowest, counter, expected", [
    (1.00, 0.80, None, 1.0),   # the drop of battery_remaining, times the 5 Wh capacity
    (0.90, 0.95, None, 0.0),   # a reading above the start is not energy given back
    (1.00, 0.80, 0.7, 0.7),    # the energy counter wins where the autopilot has one
    (None, 0.80, None, None),  # no start reading: the battery says nothing
    (1.00, None, None, None),
])
def test_observed_energy_from_counter_or_percentage(start, lowest, counter, expected):
    got = cons.observed_energy_wh(5.0, start, lowest, counter)
    assert got == (pytest.approx(expected) if expected is not None else None)


@pytest.mark.parametrize("call", [
    lambda: cons.estimate(ConsumptionPrior(), 1.0, -1.0),
    lambda: cons.initial_prior(0.0),
    lambda: ConsumptionPrior(0.0, 1.0),
    lambda: ConsumptionPrior(1.0, -1.0),
    lambda: ConsumptionPrior(math.nan, 1.0),
])
def test_nonsense_arguments_are_refused(call):
    with pytest.raises(ValueError):
        call()
