"""The variables of the six FMUs, each declared once (name, causality, start value, unit,
description, valid range): the pythonfmu slaves (slaves.py) declare them from here, and the native
build writes its config.h from here, so that checking a built native FMU imports no pythonfmu.
The value reference of a variable is its position in its FMU's table, as pythonfmu numbers them."""

from typing import NamedTuple

from . import problem

PARAMETER, INPUT, OUTPUT = "parameter", "input", "output"


class Var(NamedTuple):
    """One FMU variable as declared: name, causality, start value, unit, description, and the
    valid range where FMI's inclusive min/max can state it (modelDescription.xml carries it)."""

    name: str
    causality: str
    start: bool | int | float | str
    unit: str
    description: str
    fixed: bool = False  # a parameter that only takes effect at initialization
    min: float | int | None = None
    max: float | int | None = None


# The observer's and the FL controller's copy of the plant model, on nominal parameters.
NOMINAL_MODEL = (
    Var("Da", PARAMETER, problem.NOMINAL["Da"], "1", "Damkoehler number of the nominal model", min=0.0),
    Var("b", PARAMETER, problem.NOMINAL["b"], "1", "heat of reaction coefficient of the nominal model", min=0.0),
    Var("gamma", PARAMETER, problem.NOMINAL["gamma"], "1", "activation energy of the nominal model (> 0)", min=0.0),
)


# What both observers declare alike (in this order: it gives the value references).
OBSERVER_GAINS = (
    Var("epsilon", PARAMETER, problem.TABLE2["epsilon"], "1", "high-gain parameter (> 0)", min=0.0),
    Var("L1", PARAMETER, problem.TABLE2["L1"], "1", "observer gain coefficient for x1", min=0.0),
    Var("L2", PARAMETER, problem.TABLE2["L2"], "1", "observer gain coefficient for x2", min=0.0),
)


OBSERVER_STARTS = (
    Var("xhat1_0", PARAMETER, 0.0, "1", "initial estimate of x1", fixed=True),
    Var("xhat2_0", PARAMETER, 0.0, "1", "initial estimate of x2", fixed=True),
)


OBSERVER_IO = (
    Var("y", INPUT, 0.0, "1", "measured plant output"),
    Var("u", INPUT, 0.0, "1", "control input applied to the plant"),
    Var("xhat1", OUTPUT, 0.0, "1", "estimate of x1 (state)"),
    Var("xhat2", OUTPUT, 0.0, "1", "estimate of x2 (state)"),
)


# CSTRPlant (value reference = position)
CSTR_PLANT = (
    Var("Da", PARAMETER, problem.NOMINAL["Da"], "1", "Damkoehler number", min=0.0),
    Var("b", PARAMETER, problem.NOMINAL["b"], "1", "heat of reaction coefficient", min=0.0),
    Var("gamma", PARAMETER, problem.NOMINAL["gamma"], "1", "dimensionless activation energy (> 0)", min=0.0),
    Var("x1_0", PARAMETER, 0.0, "1", "initial dimensionless concentration", fixed=True, min=0.0, max=1.0),
    Var("x2_0", PARAMETER, 0.0, "1", "initial dimensionless temperature", fixed=True),
    Var("nsub", PARAMETER, 1, "", "RK4 substeps per communication step", min=1),
    Var(
        "noise_std",
        PARAMETER,
        0.0,
        "1",
        "standard deviation of the sensor noise on y (0: none)",
        fixed=True,
        min=0.0,
    ),
    Var("noise_seed", PARAMETER, 0, "", "seed of the sensor noise (the same seed, the same noise)", min=0),
    Var("u", INPUT, 0.0, "1", "dimensionless heat input (control)"),
    Var("d", INPUT, 0.0, "1", "disturbance on the energy balance"),
    Var("y", OUTPUT, 0.0, "1", "measured output, y = x2 plus sensor noise"),
    Var("x1", OUTPUT, 0.0, "1", "dimensionless concentration (state)"),
    Var("x2", OUTPUT, 0.0, "1", "dimensionless temperature (state)"),
)


# HighGainObserver (value reference = position)
HIGH_GAIN_OBSERVER = (
    *NOMINAL_MODEL,
    *OBSERVER_GAINS,
    *OBSERVER_STARTS,
    Var(
        "nsub",
        PARAMETER,
        0,
        "",
        "RK4 substeps per communication step; 0 = automatic (RK4, or ETDRK4 when stiff)",
        min=0,
    ),
    Var(
        "scaling",
        PARAMETER,
        "paper",
        "",
        "gain scaling: paper (l_i = L_i/eps) or khalil (l1 = L1/eps^2, l2 = L2/eps)",
    ),
    *OBSERVER_IO,
)


# ExtendedHighGainObserver (value reference = position)
EXTENDED_HIGH_GAIN_OBSERVER = (
    *NOMINAL_MODEL,
    *OBSERVER_GAINS,
    Var("L3", PARAMETER, problem.EHGO_DESIGN["L3"], "1", "observer gain coefficient for sigma", min=0.0),
    *OBSERVER_STARTS,
    Var("sigmahat_0", PARAMETER, 0.0, "1", "initial estimate of sigma", fixed=True),
    Var(
        "nsub",
        PARAMETER,
        0,
        "",
        "RK4 substeps per communication step; 0 = automatic (stable on the fast poles)",
        min=0,
    ),
    Var(
        "scaling",
        PARAMETER,
        "paper",
        "",
        "gain scaling: paper (l_i = L_i/eps) or khalil (l1 = L1/eps^2, l2 = L2/eps, l3 = L3/eps^2)",
    ),
    *OBSERVER_IO,
    Var("sigmahat", OUTPUT, 0.0, "1", "estimate of the lumped uncertainty sigma in dx2/dt (state)"),
)


# FLController (value reference = position)
FL_CONTROLLER = (
    *NOMINAL_MODEL,
    Var("k_e", PARAMETER, problem.TABLE2["k_e"], "1/s", "tracking error gain", min=0.0),
    Var("u_min", PARAMETER, -1.0e6, "1", "lower actuator limit"),
    Var("u_max", PARAMETER, 1.0e6, "1", "upper actuator limit"),
    Var("xhat1", INPUT, 0.0, "1", "estimate of x1"),
    Var("xhat2", INPUT, 0.0, "1", "estimate of x2"),
    Var("yr", INPUT, 0.0, "1", "reference for y"),
    Var("dyr", INPUT, 0.0, "1/s", "time derivative of the reference"),
    Var("u", OUTPUT, 0.0, "1", "control input (clipped to [u_min, u_max])"),
    # Last, so that the other variables keep their value references.
    Var("sigmahat", INPUT, 0.0, "1", "estimate of the lumped uncertainty, cancelled (0: the paper's law)"),
)


# PIDController (value reference = position)
PID_CONTROLLER = (
    Var("Kp", PARAMETER, problem.PID_BASELINE["Kp"], "1", "proportional gain", min=0.0),
    Var("Ki", PARAMETER, problem.PID_BASELINE["Ki"], "1/s", "integral gain", min=0.0),
    Var("Kd", PARAMETER, problem.PID_BASELINE["Kd"], "s", "derivative gain", min=0.0),
    Var("Tf", PARAMETER, 0.01, "s", "time constant of the derivative filter (0 disables D)", min=0.0),
    Var("u_min", PARAMETER, -1.0e6, "1", "lower actuator limit"),
    Var("u_max", PARAMETER, 1.0e6, "1", "upper actuator limit"),
    Var("anti_windup", PARAMETER, True, "", "stop integrating while saturated (conditional integration)"),
    Var("y", INPUT, 0.0, "1", "measured plant output"),
    Var("yr", INPUT, 0.0, "1", "reference for y"),
    Var("u", OUTPUT, 0.0, "1", "control input (clipped to [u_min, u_max])"),
)


# Signals (value reference = position)
SIGNALS = (
    Var("yr_offset", PARAMETER, problem.REFERENCE["yr_offset"], "1", "reference level before the first step"),
    Var("yr_amplitude", PARAMETER, problem.REFERENCE["yr_amplitude"], "1", "amplitude of the sinusoidal reference"),
    Var(
        "yr_omega",
        PARAMETER,
        problem.REFERENCE["yr_omega"],
        "rad/s",
        "angular frequency of the sinusoidal reference",
    ),
    Var("yr_steps", PARAMETER, "", "", "step schedule 'time:level, time:level' (empty: none)"),
    Var("d_amplitude", PARAMETER, problem.DISTURBANCE["d_amplitude"], "1", "amplitude of the disturbance"),
    Var("d_omega", PARAMETER, problem.DISTURBANCE["d_omega"], "rad/s", "angular frequency of the disturbance"),
    Var("yr", OUTPUT, 0.0, "1", "reference for y"),
    Var("dyr", OUTPUT, 0.0, "1/s", "time derivative of the reference"),
    Var("d", OUTPUT, 0.0, "1", "disturbance on the energy balance"),
)


# The tables by model name.
VARIABLES = {
    "CSTRPlant": CSTR_PLANT,
    "HighGainObserver": HIGH_GAIN_OBSERVER,
    "ExtendedHighGainObserver": EXTENDED_HIGH_GAIN_OBSERVER,
    "FLController": FL_CONTROLLER,
    "PIDController": PID_CONTROLLER,
    "Signals": SIGNALS,
}
