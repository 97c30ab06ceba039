"""The problem definition: every constant of the control problem, in one place.

Like a Reference FMU's config.h holds a model's constants, this module holds the paper's problem
(docs/model.md): the nominal plant and its uncertainty box, the reference and disturbance, the
named designs (the paper's Tables 1 and 2, the PID baseline) and, per controller kind, what is
tuned (its gains, their FMU parameters and search bounds), its system file and its other FMU
settings. The FMUs take their start values from here, the tune its bounds and box, the campaign
its controllers and ranges, the certificate its nominal plant. Adding a controller kind is one
entry in CONTROLLER_KINDS (plus its FMU and system file); tests/test_problem.py checks that every
kind is complete.

Standard library only: this module travels inside every pythonfmu FMU with the equations.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import partial
from typing import Any

# Nominal plant: the centres of the paper's uncertainty box (Section 5.1).
NOMINAL = {"Da": 0.07, "b": 8.0, "gamma": 20.0}
# The uncertainty box of the plant parameters (Section 5.1): tune scenarios, campaign ranges, certificate.
PLANT_BOX = {"Da": (0.06, 0.08), "b": (7.5, 8.5), "gamma": (18.0, 22.0)}
# Reference yr = offset + amplitude sin(omega t) and disturbance d = amplitude sin(omega t) (Section 5).
REFERENCE = {"yr_offset": 4.0, "yr_amplitude": 0.5, "yr_omega": 0.5}
DISTURBANCE = {"d_amplitude": 0.5, "d_omega": 2.0}

# The named designs (docs/model.md: each is a preset, none is "the" answer).
# Table 2: L1 = 10, L2 = 199.82, 1/epsilon = 10, k_e = 10.
TABLE2 = {"epsilon": 0.1, "L1": 10.0, "L2": 199.82, "k_e": 10.0}
# Table 1 gives only the effective observer gains l1 = 8.37, l2 = 15.42; with epsilon = 1 the
# paper's scaling (l_i = L_i / epsilon) makes L_i = l_i. Its k_e is Section 4.3's 5.7.
TABLE1 = {"epsilon": 1.0, "L1": 8.37, "L2": 15.42, "k_e": 5.7}
PID_BASELINE = {"Kp": 8.0, "Ki": 20.0, "Kd": 0.0}
# A hand-chosen extended-observer design (docs/model.md): Table 2's observer and k_e, and
# L3 = 3e4 (paper scaling: l3 = 3e5, the x2-sigma poles near -164 and -1835). At step 0.001 it
# leaves max |e| after 2 s of 1.2e-3 under d = 0.5 sin 2t on the nominal plant and the box's
# corners (Table 2's HGO-FL: 0.04-0.1); a larger L3 speeds the continuous loop up but meets the
# sampling (L3 = 1e5: 2.0e-3).
EHGO_DESIGN = {**TABLE2, "L3": 3.0e4}
# The EHGO-FL design tuned here: `orchestrator tune --controller ehgo` (GWO, seed 0, 30 x 50, step
# 0.002, J of the paper's weights 2.0904) with the native FMUs. Over the paper's 30 random draws of
# the box at step 0.001 its max |e| after 2 s is at most 4.0e-4 (HGO-FL Table 2: 0.074, the
# hand-chosen EHGO_DESIGN: 1.5e-3), peak |u| 38.7. epsilon and L2 ended on their bounds (0.5, 10).
EHGO_TUNED = {
    "epsilon": 0.5,
    "L1": 0.5817122814417651,
    "L2": 10.0,
    "L3": 7162.587205121145,
    "k_e": 9.46960221815777,
}


@dataclass(frozen=True)
class ControllerKind:
    """One kind of controller the suite tunes and compares.

    gains: tuned name -> its FMU parameter ("component.parameter"), in the tuned vector's order;
    bounds: the default search box of each gain; design: the named design a campaign falls back
    to for a gain it is not given; settings: other FMU parameters a design carries (name ->
    (parameter, default)), e.g. the observer's gain scaling; system: the built-in system file
    (orchestrator/systems/); certified: whether tuning.robust certifies its designs;
    tuning_step: the communication step a tune of this kind uses unless told otherwise."""

    name: str
    label: str
    system: str
    gains: Mapping[str, str]
    bounds: Mapping[str, tuple[float, float]]
    design: Mapping[str, float]
    design_name: str
    settings: Mapping[str, tuple[str, str]] = field(default_factory=dict)
    certified: bool = False
    tuning_step: float = 0.02  # the tune's default step: one that ranks designs as the step 0.001 does

    def parameters(self, gains: Mapping[str, float], settings: Mapping[str, object] | None = None) -> dict:
        """The FMU parameter values ("component.parameter") of a design of this kind."""
        values: dict[str, object] = {self.gains[name]: value for name, value in gains.items()}
        for name, (parameter, default) in self.settings.items():
            values[parameter] = (settings or {}).get(name, default)
        return values

    def setting(self, name: str, parameters: Mapping[str, Any]) -> Any:
        """The design setting `name` (e.g. "scaling") as FMU parameter values give it under its
        "component.parameter" key (a tune's `fixed`), else its default; None for a kind without it.
        The one reading of a setting from parameter values; `parameters` is its inverse."""
        if name not in self.settings:
            return None
        parameter, default = self.settings[name]
        return parameters.get(parameter, default)


CONTROLLER_KINDS: dict[str, ControllerKind] = {
    "fl": ControllerKind(
        name="fl",
        label="HGO-FL",
        system="paper_loop.toml",
        gains={"epsilon": "observer.epsilon", "L1": "observer.L1", "L2": "observer.L2", "k_e": "controller.k_e"},
        bounds={"epsilon": (0.02, 0.5), "L1": (1.0, 50.0), "L2": (10.0, 400.0), "k_e": (0.5, 30.0)},
        design=TABLE2,
        design_name="HGO-FL (Table 2)",
        settings={"scaling": ("observer.scaling", "paper")},
        certified=True,
    ),
    "ehgo": ControllerKind(
        name="ehgo",
        label="EHGO-FL",
        system="ehgo_loop.toml",
        gains={
            "epsilon": "observer.epsilon",
            "L1": "observer.L1",
            "L2": "observer.L2",
            "L3": "observer.L3",
            "k_e": "controller.k_e",
        },
        bounds={
            "epsilon": (0.02, 0.5),
            "L1": (0.0, 50.0),
            "L2": (10.0, 400.0),
            "L3": (1.0e3, 1.0e5),
            "k_e": (0.5, 30.0),
        },
        design=EHGO_TUNED,
        design_name="EHGO-FL (tuned)",
        settings={"scaling": ("observer.scaling", "paper")},
        # At step 0.02 the sigma estimate lags the sampling and the ranking of designs inverts
        # (L3 = 3e3 looks best there, 3e4 is best at 0.001); 0.002 ranks them as 0.001 does.
        tuning_step=0.002,
        certified=True,  # tuning.robust.certify_extended: the quintic of the loop with the EHGO
    ),
    "pid": ControllerKind(
        name="pid",
        label="PID",
        system="pid_loop.toml",
        gains={"Kp": "controller.Kp", "Ki": "controller.Ki", "Kd": "controller.Kd"},
        bounds={"Kp": (0.1, 50.0), "Ki": (0.0, 100.0), "Kd": (0.0, 2.0)},
        design=PID_BASELINE,
        design_name="PID",
    ),
}


# The kind of a design that is FMU parameters by "component.parameter" (a study's [tune.gains]
# that are no kind's gain set): tuned in a plain space, no named design, no certificate.
PARAMETER_KIND = "parameters"


def value_range(low, high) -> str:
    """A declared min/max as a user reads it: [0, inf), [1, 10], (-inf, 5]."""
    return f"{'(-inf' if low is None else f'[{low:g}'}, {'inf)' if high is None else f'{high:g}]'}"


def parameter_kind(names: Iterable[str], bounds: Mapping[str, tuple[float, float]] | None = None) -> ControllerKind:
    """The kind of a design of the FMU parameters `names` ("component.parameter"): each gain is
    named as its parameter and searched linearly in its range in `bounds`; no named design."""
    names = tuple(names)
    return ControllerKind(
        name=PARAMETER_KIND,
        label="parameters",
        system="",
        gains={name: name for name in names},
        bounds={name: (bounds or {})[name] for name in names if name in (bounds or {})},
        design={},
        design_name="parameters",
    )


def kind_named(name: str, gains: Iterable[str] = ()) -> ControllerKind:
    """The kind called `name`: a design kind, or for PARAMETER_KIND the parameters kind of the FMU
    parameters `gains`. KeyError for another name."""
    return parameter_kind(gains) if name == PARAMETER_KIND else CONTROLLER_KINDS[name]


TRANSIENT = 2.0  # s: the window of the *_after_2s metrics when a study gives no [signals] transient


@dataclass(frozen=True)
class Roles:
    """What a loop's recorded variables mean, by "component.variable" (a study's [signals]):
    the reference yr, the measured output y (e = yr - y), the control u, the (true state,
    estimate) pairs of the estimation error, the start-up window of the *_after_2s metrics and
    the |output| a tuning run is stopped at as diverged.
    Metrics, the objective, plots and traces read these instead of naming variables."""

    reference: str
    output: str
    input: str
    estimates: tuple[tuple[str, str], ...] = ()
    transient: float = TRANSIENT
    divergence: float = math.inf  # |output| beyond this stops a tuning run as diverged

    @property
    def columns(self) -> tuple[str, ...]:
        """The recorded columns these roles read: reference, output, input, the true states,
        then their estimates (a campaign trace's columns after time)."""
        return (
            self.reference,
            self.output,
            self.input,
            *(state for state, _ in self.estimates),
            *(estimate for _, estimate in self.estimates),
        )


# --- search spaces: what a tune searches, and how a searched point becomes a kind's gains ---------

SPACES = ("paper", "effective")
# The observer's injection gains l1, l2 from (epsilon, L1, L2): l1 = L1 / epsilon**p, l2 = L2 / epsilon,
# p per scaling (the same as fmus.components.equations.observer_gains; tests/test_problem.py checks).
SCALING_POWERS = {"paper": 1, "khalil": 2}
# The effective space's default box: l1 and l2 over four decades (the paper's box reaches l1 in
# [2, 2500] and l2 in [20, 20000]), k_e as the paper's space.
EFFECTIVE_BOUNDS = {"l1": (1.0, 1e4), "l2": (1.0, 1e4), "k_e": (0.5, 30.0)}


def _identity(values: Mapping[str, float]) -> dict[str, float]:
    return dict(values)


def _effective_to_paper(values: Mapping[str, float], epsilon: float, scaling: str) -> dict[str, float]:
    """(l1, l2, k_e) -> the paper's (epsilon, L1, L2, k_e) at the chosen epsilon."""
    power = SCALING_POWERS[scaling]
    return {"epsilon": epsilon, "L1": values["l1"] * epsilon**power, "L2": values["l2"] * epsilon, "k_e": values["k_e"]}


@dataclass(frozen=True)
class SearchSpace:
    """The coordinates a tune searches and the map to a controller kind's gains.

    names: the searched variables, in the optimizer's order; bounds: their box (natural units);
    log: the variables searched as log10 (their range spans a decade or more), so the optimizer
    moves in log10 units; to_gains: searched values by name -> the kind's gains by name."""

    name: str
    names: tuple[str, ...]
    bounds: Mapping[str, tuple[float, float]]
    log: frozenset[str] = frozenset()
    to_gains: Callable[[Mapping[str, float]], dict[str, float]] = _identity

    def optimizer_bounds(self) -> list[tuple[float, float]]:
        """The box the optimizer searches (log10 of the log-scaled variables)."""
        return [
            (math.log10(low), math.log10(high)) if name in self.log else (low, high)
            for name, (low, high) in ((n, self.bounds[n]) for n in self.names)
        ]

    def natural(self, vector: Sequence[float]) -> dict[str, float]:
        """An optimizer's point as the searched variables' values by name."""
        return {
            name: 10.0 ** float(v) if name in self.log else float(v) for name, v in zip(self.names, vector, strict=True)
        }

    def gains(self, vector: Sequence[float]) -> dict[str, float]:
        """An optimizer's point as the kind's gains by name."""
        return self.to_gains(self.natural(vector))

    def gain_bounds(self) -> dict[str, tuple[float, float]]:
        """The range of each gain over the box (every map here is monotone in each variable)."""
        low = self.to_gains({n: self.bounds[n][0] for n in self.names})
        high = self.to_gains({n: self.bounds[n][1] for n in self.names})
        return {g: (min(low[g], high[g]), max(low[g], high[g])) for g in low}


def search_space(
    kind: ControllerKind,
    name: str = "paper",
    bounds: Mapping[str, tuple[float, float]] | None = None,
    epsilon: float | None = None,
    scaling: str = "paper",
) -> SearchSpace:
    """The space `name` for `kind`: "paper" searches the kind's gains as they are; "effective"
    (HGO-FL only) searches (l1, l2, k_e) at a fixed epsilon (default Table 2's), log-scaled where
    a range spans a decade or more. `bounds` replace the default box per variable (checked by
    the caller). ValueError for an unknown space or a kind without it."""
    if name not in SPACES:
        raise ValueError(f"space = {name!r} must be one of {', '.join(SPACES)}")
    if name == "paper":
        box = {**kind.bounds, **(bounds or {})}
        return SearchSpace("paper", tuple(kind.gains), {n: box[n] for n in kind.gains})
    if set(kind.gains) != {"epsilon", "L1", "L2", "k_e"}:
        raise ValueError(f"space = 'effective' applies to the HGO-FL design, not to {kind.name}")
    if scaling not in SCALING_POWERS:
        raise ValueError(f"observer.scaling = {scaling!r} must be one of {', '.join(SCALING_POWERS)}")
    box = {**EFFECTIVE_BOUNDS, **(bounds or {})}
    log = frozenset(n for n, (low, high) in box.items() if low > 0 and high >= 10 * low)
    chosen = float(kind.design["epsilon"] if epsilon is None else epsilon)
    return SearchSpace(
        "effective",
        tuple(EFFECTIVE_BOUNDS),
        {n: box[n] for n in EFFECTIVE_BOUNDS},
        log,
        partial(_effective_to_paper, epsilon=chosen, scaling=scaling),
    )


def controller_kind(name: str, where: str = "controller") -> ControllerKind:
    """The kind called `name`, or ValueError naming `where` and the kinds there are."""
    if name not in CONTROLLER_KINDS:
        raise ValueError(f"{where} = {name!r} must be one of {', '.join(CONTROLLER_KINDS)}")
    return CONTROLLER_KINDS[name]


def interval(pair: object, where: str, error: type[Exception] = ValueError) -> tuple[float, float]:
    """`pair` as a checked (low, high) of two finite numbers with low <= high, else `error`
    naming `where` (the key or flag it came from). The one [low, high] check of the suite."""
    if not (
        isinstance(pair, (list, tuple))
        and len(pair) == 2
        and all(isinstance(v, numbers.Real) and not isinstance(v, bool) for v in pair)
    ):
        raise error(f"{where} = {pair!r} must be a [low, high] pair of two finite numbers")
    if not all(math.isfinite(v) for v in pair):
        raise error(f"{where} = {pair!r} is not finite: [low, high] must be two finite numbers")
    low, high = float(pair[0]), float(pair[1])
    if low > high:
        raise error(f"{where}: low {pair[0]!r} > high {pair[1]!r}")
    return low, high
