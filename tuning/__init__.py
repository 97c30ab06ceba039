"""Optimizers and robust-stability certificates for tuning the HGO/FL gains, free of any FMU or file.

The optimizers: GWO and its PSO/GA baselines behind one ask/tell interface.

`minimize(fun, bounds, method="gwo")` is the scipy-style front; `make_optimizer` gives the
ask/tell object a tuning orchestrator drives; `tuning.benchmarks` holds shifted test functions
and the comparison with mealpy's and niapy's GWO.
"""

from tuning.optimizer import IterationRecord, Optimizer, OptimizeResult, make_optimizer, minimize

__all__ = ["IterationRecord", "OptimizeResult", "Optimizer", "make_optimizer", "minimize"]
