"""The paper's closed loop as one monolithic ODE: the independent check of the co-simulation.

States (x1, x2, xhat1, xhat2); u is the FL law evaluated continuously (no hold), so the
co-simulation's zero-order hold shows up as a first-order difference in the step. Two
integrators: scipy's solve_ivp (tight tolerances) for the tests and `--verify`, and a
pure-Python RK4 for the benchmark's monolithic row. Both use the same equations module the
FMUs carry; parameters are named as in the paper loop ("plant.Da", "observer.epsilon", ...),
with the FMUs' declared start values as defaults.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.integrate import solve_ivp

from fmus.components import equations as eq
from fmus.components.variables import VARIABLES

_LOOP = {"signals": "Signals", "controller": "FLController", "plant": "CSTRPlant", "observer": "HighGainObserver"}


@dataclass(frozen=True)
class LoopParameters:
    """Every number of the paper loop, resolved from defaults and "component.name" overrides."""

    values: dict

    @classmethod
    def resolve(cls, overrides: dict | None = None) -> LoopParameters:
        values = {
            f"{instance}.{var.name}": var.start
            for instance, model in _LOOP.items()
            for var in VARIABLES[model]
            if var.causality == "parameter"
        }
        for key, value in (overrides or {}).items():
            if key not in values:
                raise KeyError(f"the reference loop has no parameter {key!r}")
            values[key] = value
        return cls(values)

    def __getitem__(self, key: str):
        return self.values[key]


def _loop_functions(p: LoopParameters):
    """(rhs(t, state), control(t, xhat1, xhat2)) closures over the resolved parameters."""
    Da, b, gamma = p["plant.Da"], p["plant.b"], p["plant.gamma"]
    nDa, nb, ngamma = p["observer.Da"], p["observer.b"], p["observer.gamma"]
    l1, l2 = eq.observer_gains(p["observer.epsilon"], p["observer.L1"], p["observer.L2"], p["observer.scaling"])
    cDa, cb, cgamma = p["controller.Da"], p["controller.b"], p["controller.gamma"]
    k_e, u_min, u_max = p["controller.k_e"], p["controller.u_min"], p["controller.u_max"]
    offset, amplitude, omega = p["signals.yr_offset"], p["signals.yr_amplitude"], p["signals.yr_omega"]
    steps = eq.parse_steps(p["signals.yr_steps"])
    d_amplitude, d_omega = p["signals.d_amplitude"], p["signals.d_omega"]

    def control(t, xh1, xh2):
        yr, dyr = eq.reference(t, offset, amplitude, omega, steps)
        return eq.fl_control(xh1, xh2, yr, dyr, cDa, cb, cgamma, k_e, u_min, u_max)

    def rhs(t, state):
        x1, x2, xh1, xh2 = state
        u = control(t, xh1, xh2)
        d = eq.disturbance(t, d_amplitude, d_omega)
        dx1, dx2 = eq.plant_rhs(x1, x2, u, d, Da, b, gamma)
        dxh1, dxh2 = eq.observer_rhs(xh1, xh2, x2, u, nDa, nb, ngamma, l1, l2)
        return dx1, dx2, dxh1, dxh2

    return rhs, control


def initial_state(p: LoopParameters) -> tuple[float, float, float, float]:
    return p["plant.x1_0"], p["plant.x2_0"], p["observer.xhat1_0"], p["observer.xhat2_0"]


def solve_reference(
    times: np.ndarray, overrides: dict | None = None, method: str = "LSODA", rtol: float = 1e-10, atol: float = 1e-12
) -> dict[str, np.ndarray]:
    """Integrate the monolithic loop with solve_ivp; return columns named like the master's."""
    p = LoopParameters.resolve(overrides)
    rhs, control = _loop_functions(p)
    times = np.asarray(times, dtype=float)
    # max_step keeps the integrator from stepping over a reference step or the fast transient.
    solution = solve_ivp(
        rhs, (times[0], times[-1]), initial_state(p), method=method, t_eval=times, rtol=rtol, atol=atol, max_step=0.01
    )
    if not solution.success:
        raise RuntimeError(f"reference integration failed: {solution.message}")
    x1, x2, xh1, xh2 = solution.y
    u = np.array([control(t, a, c) for t, a, c in zip(times, xh1, xh2, strict=True)])
    return {
        "time": times,
        "plant.x1": x1,
        "plant.x2": x2,
        "plant.y": x2,
        "observer.xhat1": xh1,
        "observer.xhat2": xh2,
        "controller.u": u,
    }


def rk4_monolithic(step: float, n_steps: int, overrides: dict | None = None) -> tuple[float, float, float, float]:
    """Pure-Python fixed-step RK4 of the monolithic loop; returns the final state."""
    p = LoopParameters.resolve(overrides)
    rhs, _ = _loop_functions(p)
    state = initial_state(p)
    t0 = 0.0
    half = 0.5 * step
    for k in range(n_steps):
        t = t0 + k * step
        a = rhs(t, state)
        s2 = tuple(x + half * d for x, d in zip(state, a, strict=True))
        b = rhs(t + half, s2)
        s3 = tuple(x + half * d for x, d in zip(state, b, strict=True))
        c = rhs(t + half, s3)
        s4 = tuple(x + step * d for x, d in zip(state, c, strict=True))
        d4 = rhs(t + step, s4)
        state = tuple(
            x + step / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
            for x, k1, k2, k3, k4 in zip(state, a, b, c, d4, strict=True)
        )
    return state
