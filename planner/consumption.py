"""How much more (or less) energy the vehicle really draws than the plan's energy model says.

The *consumption scale* is observed battery energy / energy the plan's model counts for the
progress made along the planned path (`planner.return_policy.flown_energy_wh`). The flight
executor multiplies the model by it to estimate the energy needed to return home (the RTL
decision) and to replan what a cut-short sortie left (`planner.fly`). One function,
`estimate`, gives it in the air and after the landing, so the two can never disagree.

The estimate is a weighted mean of a prior and the sortie's evidence::

    scale = (prior_scale · prior_weight_wh + observed_wh) / (prior_weight_wh + modelled_wh)

clamped to `SCALE_BOUNDS`. Read as a Bayesian update, the prior counts as `prior_weight_wh`
watt-hours of modelled flight already seen at `prior_scale`; the confidence of the result,
`weight_wh = prior_weight_wh + modelled_wh`, grows with every modelled watt-hour flown, i.e.
with flight time (the model never draws less than 90 % of hover power). A few seconds of
flight therefore move the scale by at most |observed_wh − prior_scale · modelled_wh| /
prior_weight_wh, and as the sortie goes on the scale converges to the observed ratio.

Why not the plain ratio observed/modelled: early in a sortie both are small and the battery's
share is not proportional to the model's. On PX4 SIH the battery drains linearly in armed time
(SIM_BAT_DRAIN), also on the ground before the take-off while the model counts nothing yet,
`battery_remaining` is filtered and comes in 1 % steps; the ratio was 2.0–2.5 for the first
~25 s of every sortie and 0.9–1.1 over the whole sortie, so the plain ratio sent every sortie
home right after its take-off.

The prior:

* before the first sortie: scale 1 (the plan's model), weighing `INITIAL_WEIGHT_FRACTION` of
  the pack's capacity (`initial_prior`). Lighter priors let the first seconds of a sortie
  decide; heavier ones let a pack that really draws 1.5–2× its model run low before the
  estimate follows it. 10 % keeps both within the reserve: PX4 SIH's linear drain
  (`tests/px4`) and a pack drawing 1.5× the model (`tests/integration/test_fly.py`);
* after each landing: that sortie's final estimate with its weight (`next_prior`), capped at
  `MAX_WEIGHT_FRACTION` of the pack, so that over a long flight day the estimate can still
  follow a real change (an ageing or swapped pack, wind, a heavier payload).

The observed energy (`observed_energy_wh`) comes from the battery's energy counter
(BATTERY_STATUS.energy_consumed) where the autopilot reports one — it integrates V·I and is
neither filtered nor rounded to whole percent — and otherwise from the drop of
`battery_remaining` (fraction × capacity) from the sortie's start to the lowest value seen
while the vehicle was armed: a pack does not recharge in flight, and PX4's reading climbs back
towards 100 % within seconds of the disarm, which must not count as energy given back.

Every function here is pure; the values are frozen dataclasses.
"""

from __future__ import annotations

from dataclasses import dataclass

SCALE_BOUNDS = (0.5, 5.0)  # the scale never leaves these, however odd the readings
INITIAL_WEIGHT_FRACTION = 0.10  # the first prior weighs this fraction of the pack (in Wh)
MAX_WEIGHT_FRACTION = 1.0  # a prior carried across landings weighs at most one pack


@dataclass(frozen=True)
class ConsumptionPrior:
    """What is believed before a sortie: `scale`, worth `weight_wh` Wh of modelled flight."""

    scale: float = 1.0
    weight_wh: float = 0.0

    def __post_init__(self) -> None:
        if not self.scale > 0 or not self.weight_wh >= 0:
            raise ValueError(f"a prior needs scale > 0 and weight_wh >= 0, got {self}")


@dataclass(frozen=True)
class ConsumptionEstimate:
    """The scale after `observed_wh` (None: unknown) against `modelled_wh` of this sortie.

    `weight_wh` is the confidence: the prior's weight plus the modelled energy that counted
    as evidence (none while the battery says nothing). `ratio` is the plain observed/modelled.
    """

    scale: float
    weight_wh: float
    prior: ConsumptionPrior
    observed_wh: float | None
    modelled_wh: float

    @property
    def ratio(self) -> float | None:
        if self.observed_wh is None or self.modelled_wh <= 0:
            return None
        return self.observed_wh / self.modelled_wh


def clamp_scale(scale: float) -> float:
    """`scale` limited to `SCALE_BOUNDS`."""
    lo, hi = SCALE_BOUNDS
    return min(max(scale, lo), hi)


def initial_weight_wh(capacity_wh: float) -> float:
    """The weight of the first prior: `INITIAL_WEIGHT_FRACTION` of the pack, in Wh."""
    _check_capacity(capacity_wh)
    return INITIAL_WEIGHT_FRACTION * capacity_wh


def max_weight_wh(capacity_wh: float) -> float:
    """The most a prior carried across landings may weigh: `MAX_WEIGHT_FRACTION` of the pack."""
    _check_capacity(capacity_wh)
    return MAX_WEIGHT_FRACTION * capacity_wh


def initial_prior(capacity_wh: float) -> ConsumptionPrior:
    """The prior before the first sortie: the plan's model (×1), weighing `initial_weight_wh`."""
    return ConsumptionPrior(1.0, initial_weight_wh(capacity_wh))


def saved_prior(scale: float, weight_wh: float | None, capacity_wh: float) -> ConsumptionPrior:
    """The prior kept in a flight state. A state written before weights were kept has none
    (`weight_wh` None): its scale then weighs as much as a first prior."""
    weight = initial_weight_wh(capacity_wh) if weight_wh is None else weight_wh
    return ConsumptionPrior(clamp_scale(scale), min(max(weight, 0.0), max_weight_wh(capacity_wh)))


def estimate(prior: ConsumptionPrior, observed_wh: float | None,
             modelled_wh: float) -> ConsumptionEstimate:
    """The consumption scale after this sortie's evidence so far (see the module doc).

    * `prior` — the belief before the sortie;
    * `observed_wh` — energy the battery says the sortie used (`observed_energy_wh`); None
      while it says nothing, which leaves the prior as it is; a negative reading counts as 0;
    * `modelled_wh` — the plan's model integrated over the same flight, >= 0.

    The result lies in `SCALE_BOUNDS`, does not decrease as `observed_wh` grows, and tends to
    `observed_wh / modelled_wh` as `modelled_wh` grows at a fixed ratio.
    """
    if not modelled_wh >= 0:
        raise ValueError(f"modelled_wh must be >= 0, got {modelled_wh}")
    if observed_wh is None:
        return ConsumptionEstimate(clamp_scale(prior.scale), prior.weight_wh, prior, None,
                                   modelled_wh)
    observed_wh = max(observed_wh, 0.0)
    weight = prior.weight_wh + modelled_wh
    if weight <= 0:  # no prior weight and nothing flown: nothing to go on but the prior
        return ConsumptionEstimate(clamp_scale(prior.scale), 0.0, prior, observed_wh, modelled_wh)
    scale = (prior.scale * prior.weight_wh + observed_wh) / weight
    return ConsumptionEstimate(clamp_scale(scale), weight, prior, observed_wh, modelled_wh)


def next_prior(final: ConsumptionEstimate, capacity_wh: float) -> ConsumptionPrior:
    """The prior for the next sortie once this one has landed: its final estimate, weighing
    what it weighed then (prior + this sortie's modelled Wh), at most `max_weight_wh`."""
    return ConsumptionPrior(final.scale, min(final.weight_wh, max_weight_wh(capacity_wh)))


def observed_energy_wh(capacity_wh: float, start_fraction: float | None,
                       lowest_fraction: float | None, counter_wh: float | None) -> float | None:
    """Energy the battery says this sortie used, in Wh (None: it says nothing).

    * `counter_wh` — the increase of the battery's energy counter over the sortie, where the
      autopilot reports one (BATTERY_STATUS.energy_consumed): used as it is when not None;
    * else `start_fraction − lowest_fraction` of `capacity_wh`: `battery_remaining` when the
      sortie started, and the lowest value seen since while armed (never below 0).
    """
    _check_capacity(capacity_wh)
    if counter_wh is not None:
        return counter_wh
    if start_fraction is None or lowest_fraction is None:
        return None
    return max(start_fraction - lowest_fraction, 0.0) * capacity_wh


def _check_capacity(capacity_wh: float) -> None:
    if not capacity_wh > 0:
        raise ValueError(f"capacity_wh must be positive, got {capacity_wh}")
