"""Observers (libcosim's role): what a run records, and the monitor that may end it early.

The recorder says which outputs a system records (the `record` list, default every Real
output) and checks the loop's roles name recorded outputs; a Recording is one run's
preallocated table of those columns, filled from the steppers' full rows of values. A monitor
(tuning's pruning, a divergence bound) sees the samples recorded so far and returns a Stop to
end the run, or None.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import NamedTuple, Protocol

import numpy as np

from fmus.components.problem import Roles
from orchestrator.cosim.errors import ConfigError
from orchestrator.cosim.instances import Description, kind
from orchestrator.cosim.result import Stop
from orchestrator.cosim.system import Connection, Experiment, split_name


class Monitor(Protocol):
    """Sees the samples recorded so far (a structured array, a field per column) and returns a
    Stop to end the run (stopped on purpose, e.g. pruned, or diverged), or None to go on.

    A monitor whose looks the compiled core can make itself also has a `watch` (a Watch, or None)
    and `stopped(code, J)`, the Stop for the core's verdict: the run then needs one call into the
    core, not one per look, and the core sets the monitor's `integrals` to J's three integrals
    over the samples recorded (cost_integrals' of them, to the bit)."""

    def __call__(self, samples: np.ndarray) -> Stop | None: ...


class Watch(NamedTuple):
    """The tuning objective's pruning look in the compiled core's terms (_stepper.c's run): the
    positions of the output and of J's integrands (cost_integrals' order) in the steppers' full
    rows (time and every output value: a Recorder's column_index of the recorded columns), the
    divergence bound, J's weights, and how the finished scenarios' scores (`prior`: their max for
    `worst`, else their sum over `scenarios`) bound the design's J against `bound`. The fields
    are in the order run's watch argument takes them, after the look interval."""

    output: int
    divergence: float
    columns: np.ndarray
    weights: tuple[float, float, float]
    worst: bool
    prior: float
    scenarios: int
    bound: float


class Recording:
    """One run's recorded samples: a preallocated table of the recorded columns, filled from
    full rows (time and every output value) as the steppers produce them."""

    def __init__(self, columns: list[str], column_index: np.ndarray, dtype: np.dtype, capacity: int, whole: bool):
        self.table = np.empty((capacity, len(columns)))
        self.column_index, self.dtype, self.capacity, self.filled = column_index, dtype, capacity, 0
        self.whole = whole  # every value recorded, in order: full rows are the table's rows
        self.looking_s = 0.0  # the seconds the monitor's looks took, within the stepping (not steps)

    def full_rows(self, width: int) -> np.ndarray:
        """An array for full rows of `width` values: the table itself where every value is recorded
        in order (the default record), so that the compiled core writes the samples in place."""
        if self.whole and self.table.shape[1] == width:
            return self.table
        return np.empty((self.capacity, width))

    def take(self, rows: Sequence | np.ndarray) -> None:
        """Copy the recorded columns of the full rows[filled:] into the table (rows that are a
        view of the table are there already)."""
        if len(rows) > self.filled:
            if getattr(rows, "base", None) is not self.table:  # a slice of full_rows' table is filled
                self.table[self.filled : len(rows)] = np.asarray(rows[self.filled :])[:, self.column_index]
            self.filled = len(rows)

    def samples(self) -> np.ndarray:
        """The rows filled so far, as a structured array (a view, no copy)."""
        return self.table[: self.filled].view(self.dtype).reshape(self.filled)


class Recorder:
    """Which outputs a system records: `record` ("component.output" names, default every
    output of `names`, the plan's values), refused with ConfigError when one is no Real output."""

    def __init__(self, record: list[str] | None, names: list[str], components: Mapping[str, Description]):
        index = {name: k for k, name in enumerate(names)}
        taken = []
        for text in record or names:
            owner, variable = split_name(text, "recorded variable")
            if owner not in components:
                raise ConfigError(f"recorded variable {text}: no component named {owner!r}")
            components[owner].variable(variable, "recorded")
            if f"{owner}.{variable}" not in index:
                raise ConfigError(f"recorded variable {text} is not a Real output")
            taken.append(index[f"{owner}.{variable}"])
        self.columns = ["time", *(record or names)]
        self.column_index = np.array([0] + [1 + k for k in taken], dtype=np.intp)
        self.dtype = np.dtype([(name, np.float64) for name in self.columns])
        self.whole = bool(np.array_equal(self.column_index, np.arange(1 + len(names))))  # once, not per run

    def recording(self, experiment: Experiment) -> Recording:
        """An empty recording for a run of `experiment`, or ConfigError when it cannot fit."""
        samples = experiment.n_steps // experiment.record_every + 1
        try:
            return Recording(self.columns, self.column_index, self.dtype, samples, self.whole)
        except MemoryError:
            raise ConfigError(
                f"experiment: {samples:,} samples of {len(self.columns)} values (stop {experiment.stop:g} every "
                f"{experiment.output_interval:g}) do not fit in memory; shorten stop or lengthen output_interval"
            ) from None

    def check_roles(
        self, roles: Roles | None, components: Mapping[str, Description], connections: list[Connection], source: str
    ) -> None:
        """Refuse [signals] roles the metrics could not read, naming the file, key and value: a
        role must name a recorded Real output (a plant's input is fed by an output: the message
        names it)."""
        if roles is None:
            return
        named = [(f"signals.{key}", getattr(roles, key)) for key in ("reference", "output", "input")]
        named += [(f"signals.estimates.{state!r}", estimate) for state, estimate in roles.estimates]
        named += [("signals.estimates (a state)", state) for state, _ in roles.estimates]
        for where, text in named:
            owner, variable = split_name(text, where)
            problem = None
            if owner not in components:
                problem = f"no component named {owner!r} (components: {', '.join(components)})"
            elif variable not in components[owner].variables:
                problem = f"component {owner} has no variable {variable!r}"
            else:
                v = components[owner].variables[variable]
                if v.causality != "output" or kind(v) != "Real":
                    fed = [c for c in connections if (c.dst, c.input) == (owner, variable)]
                    hint = f"; it is fed by {fed[0].src}.{fed[0].output}: name that" if fed else ""
                    article = "an" if v.causality in ("input", "output") else "a"
                    problem = f"{article} {v.causality} ({kind(v)}), not a Real output the master records{hint}"
                elif text not in self.columns:
                    problem = "not recorded (add it to record)"
            if problem:
                raise ConfigError(f"{source}: {where} = {text!r}: {problem}")
