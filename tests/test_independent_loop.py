"""The closed loops against a reference typed again from the paper, sharing no code with the FMUs.

Nothing here imports fmus.components.equations or orchestrator.reference: the plant (eqs. 4-5),
the high-gain observer (eqs. 29-30) with both gain scalings, the FL law (eqs. 26-28) and the PID
(derivative filter, conditional-integration anti-windup) are written out below from the paper,
docs/model.md and the README's table of the FMUs, and integrated by scipy's solve_ivp.

Two references:

- the sampled-data loop exactly as our Gauss-Seidel master couples it (signals, controller, plant,
  observer; inputs held over each communication step), each step's ODE solved by solve_ivp to
  1e-12. It differs from the FMU loop only by the FMUs' own integrators (RK4, ETDRK4: fourth
  order), so the bounds are tight;
- the continuous loop (u evaluated continuously, no hold), which the co-simulation approaches to
  first order in the step.
"""

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from orchestrator.cosim.master import CoSimulation
from orchestrator.systems import builtin_system

# Nominal model and the paper's Table 2 design (README, "The FMUs").
DA, B, GAMMA = 0.07, 8.0, 20.0
TABLE2 = dict(epsilon=0.1, L1=10.0, L2=199.82, k_e=10.0)
TIGHT = dict(method="DOP853", rtol=1e-12, atol=1e-12)


def phi(x2, gamma):
    """Arrhenius factor exp(gamma*x2 / (gamma + x2)) (paper eq. 4)."""
    return math.exp(gamma * x2 / (gamma + x2))


def plant(x, u, d, Da, b, gamma):
    """Paper eqs. 4-5: dx1/dt = -x1 + Da(1-x1)phi(x2), dx2/dt = -x2 - b Da(1-x1)phi(x2) + u + d."""
    x1, x2 = x
    rate = Da * (1 - x1) * phi(x2, gamma)
    return [-x1 + rate, -x2 - b * rate + u + d]


def gains(epsilon, L1, L2, scaling):
    """Observer injection gains: paper l_i = L_i/eps; khalil l1 = L1/eps^2, l2 = L2/eps."""
    if scaling == "khalil":
        return L1 / epsilon**2, L2 / epsilon
    return L1 / epsilon, L2 / epsilon


def observer(xh, y, u, l1, l2):
    """Paper eqs. 29-30: the nominal model plus (l1, l2)*(y - xhat2)."""
    f1, f2 = plant(xh, u, 0.0, DA, B, GAMMA)
    return [f1 + l1 * (y - xh[1]), f2 + l2 * (y - xh[1])]


def fl_law(xh1, xh2, yr, dyr, k_e, u_min=-1e6, u_max=1e6):
    """Paper eqs. 26-28: u = xhat2 + b Da (1-xhat1) phi(xhat2) + dyr - k_e (xhat2 - yr), clipped."""
    u = xh2 + B * DA * (1 - xh1) * phi(xh2, GAMMA) + dyr - k_e * (xh2 - yr)
    return min(max(u, u_min), u_max)


def signals(t):
    """yr = 4 + 0.5 sin(0.5 t), its derivative, and d = 0.5 sin(2 t) (Section 5.1)."""
    return 4 + 0.5 * math.sin(0.5 * t), 0.25 * math.cos(0.5 * t), 0.5 * math.sin(2 * t)


def hold(rhs, x, h):
    """The state after h of dx/dt = rhs(x) with every input held (the zero-order hold)."""
    # A small first step: the observer is stiff (fast pole near -2000), and an explicit trial
    # step of the default size would leave the model's domain.
    return solve_ivp(lambda t, z: rhs(z), (0.0, h), x, first_step=min(h, 1e-5), **TIGHT).y[:, -1]


def sampled_fl_loop(h, n, epsilon, L1, L2, k_e, scaling, plant_parameters=(DA, B, GAMMA)):
    """The Gauss-Seidel sampled-data FL loop; rows (t, x1, x2, xhat1, xhat2, u) at every step.

    Per step from t: the signals move to t + h; the controller evaluates the law on xhat(t) and
    yr(t + h); the plant integrates with that u and d(t + h) held; the observer then sees
    y(t + h) and u, both held.
    """
    l1, l2 = gains(epsilon, L1, L2, scaling)
    x, xh = np.zeros(2), np.zeros(2)
    yr, dyr, _ = signals(0.0)
    rows = [(0.0, *x, *xh, fl_law(*xh, yr, dyr, k_e))]
    for k in range(n):
        yr, dyr, d = signals((k + 1) * h)
        u = fl_law(*xh, yr, dyr, k_e)
        x = hold(lambda z, u=u, d=d: plant(z, u, d, *plant_parameters), x, h)
        xh = hold(lambda z, x=x, u=u: observer(z, x[1], u, l1, l2), xh, h)
        rows.append(((k + 1) * h, *x, *xh, u))
    return np.array(rows)


def pid_law(e, integral, e_filtered, Kp, Ki, Kd, Tf, u_min, u_max):
    """u = Kp e + Ki int(e) + Kd de_f/dt with de_f/dt = (e - e_f)/Tf, clipped; and the side it
    saturates on (+1 above u_max, -1 below u_min, 0 inside)."""
    u = Kp * e + Ki * integral + Kd * (e - e_filtered) / Tf
    return (u_max, 1) if u > u_max else (u_min, -1) if u < u_min else (u, 0)


def sampled_pid_loop(h, n, Kp, Ki, Kd, Tf, u_min, u_max, anti_windup):
    """The Gauss-Seidel sampled-data PID loop (PIDController's documented discrete semantics);
    rows (t, x1, x2, u, integral, side*e: positive while the output on the old states is saturated
    on the side the error pushes it to).

    Per step from t: e = yr(t + h) - y(t) (the controller runs before the plant); the output on
    the old states decides the saturation; the integral gains e*h unless anti-windup is on and
    the output is saturated on the side e pushes it to; the filter state follows
    de_f/dt = (e - e_f)/Tf exactly over h; the plant gets the output on the new states.
    """
    x = np.zeros(2)
    yr, _, _ = signals(0.0)
    integral, e_filtered = 0.0, yr - x[1]  # the filter starts on the error: no derivative kick
    rows = [(0.0, *x, pid_law(yr - x[1], integral, e_filtered, Kp, Ki, Kd, Tf, u_min, u_max)[0], integral, 0)]
    for k in range(n):
        yr, _, d = signals((k + 1) * h)
        e = yr - x[1]
        _, side = pid_law(e, integral, e_filtered, Kp, Ki, Kd, Tf, u_min, u_max)
        if not (anti_windup and side * Ki * e > 0):
            integral += e * h
        e_filtered = e + (e_filtered - e) * math.exp(-h / Tf)
        u, _ = pid_law(e, integral, e_filtered, Kp, Ki, Kd, Tf, u_min, u_max)
        x = hold(lambda z, u=u, d=d: plant(z, u, d, DA, B, GAMMA), x, h)
        rows.append(((k + 1) * h, *x, u, integral, side * e))
    return np.array(rows)


def run_fmus(fmu_dir, controller, h, stop, parameters):
    system = builtin_system(controller, fmu_dir=fmu_dir)
    with CoSimulation(system) as cosim:
        result = cosim.run(parameters, replace(system.experiment, step=h, stop=stop, output_interval=h))
    assert result.ok, result.describe()
    return result


# Against the sampled-data reference the FMUs differ only by their integrators. The plant takes
# one RK4 step per communication step (h = 0.01, its poles near -1 to -10: error of order
# (10 h)^4 / 120, 1e-8); the observer is set to 100 RK4 substeps (|fast pole| x substep = 0.2, its
# automatic ETDRK4 step is checked against the continuous loop below). Measured: 3e-7 on x2 and
# xhat2 (values near 4), 1.2e-6 on u (near 40), so 8e-8 relative to each column's size. (The
# automatic ETDRK4 step against this reference, Table 2: 1.9e-3 on xhat2 at h = 0.01, 4.8e-5 at
# 0.002, 4.0e-6 at 0.001, from the start-up transient, where the reaction term follows the fast
# pole within a step.)
SAMPLED_BOUND = 1e-6


@pytest.mark.parametrize(
    "scaling, design",
    [
        ("paper", TABLE2),
        ("khalil", dict(epsilon=0.2, L1=10.0, L2=199.82, k_e=5.7)),
    ],
)
def test_fl_loop_is_the_sampled_data_loop_of_the_paper_equations(fmu_dir, scaling, design):
    """Plant, observer (gains by the named scaling) and FL law, all five columns, against the
    reference; and the other scaling's formula is far off, so the check tells them apart."""
    h, stop = 0.01, 0.6
    reference = sampled_fl_loop(h, round(stop / h), scaling=scaling, **design)
    result = run_fmus(
        fmu_dir,
        "fl",
        h,
        stop,
        {
            "observer.scaling": scaling,
            "observer.nsub": 100,
            **{f"observer.{k}": v for k, v in design.items() if k != "k_e"},
            "controller.k_e": design["k_e"],
        },
    )
    for column, name in enumerate(["plant.x1", "plant.x2", "observer.xhat1", "observer.xhat2", "controller.u"], 1):
        scale = max(1.0, float(np.max(np.abs(reference[:, column]))))
        error = np.max(np.abs(result[name] - reference[:, column])) / scale
        assert error < SAMPLED_BOUND, (name, error)
    other = sampled_fl_loop(h, 20, scaling="paper" if scaling == "khalil" else "khalil", **design)
    assert np.max(np.abs(result["observer.xhat1"][:21] - other[:, 3])) > 1e3 * SAMPLED_BOUND


def test_fl_loop_with_an_uncertain_plant_and_actuator_limits(fmu_dir):
    """The drawn plant differs from the nominal model the observer and the law carry; the law
    clips to [u_min, u_max] (a tight limit is active during the start-up transient)."""
    h, stop, plant_parameters = 0.01, 0.8, (0.062, 8.4, 18.5)
    l1, l2 = gains(0.1, 10.0, 199.82, "paper")
    x, xh, rows = np.zeros(2), np.zeros(2), []
    for k in range(round(stop / h)):
        yr, dyr, d = signals((k + 1) * h)
        u = fl_law(*xh, yr, dyr, 10.0, u_min=-5.0, u_max=20.0)
        x = hold(lambda z, u=u, d=d: plant(z, u, d, *plant_parameters), x, h)
        xh = hold(lambda z, x=x, u=u: observer(z, x[1], u, l1, l2), xh, h)
        rows.append((u, *x, *xh))
    reference = np.array(rows)
    result = run_fmus(
        fmu_dir,
        "fl",
        h,
        stop,
        {
            "plant.Da": 0.062,
            "plant.b": 8.4,
            "plant.gamma": 18.5,
            "observer.nsub": 100,
            "controller.u_min": -5.0,
            "controller.u_max": 20.0,
        },
    )
    assert np.sum(reference[:, 0] == 20.0) > 5  # the limit really acts
    for column, name in enumerate(["controller.u", "plant.x1", "plant.x2", "observer.xhat1", "observer.xhat2"]):
        scale = max(1.0, float(np.max(np.abs(reference[:, column]))))
        assert np.max(np.abs(result[name][1:] - reference[:, column])) < SAMPLED_BOUND * scale, name


@pytest.mark.parametrize("anti_windup", [True, False])
def test_pid_loop_is_the_sampled_data_pid_of_its_documented_law(fmu_dir, anti_windup):
    """A PID with all three terms and an actuator limit that saturates the start (u = Kp*4 = 32
    against u_max = 12; the steady state needs about 9.3): anti-windup on and off."""
    gains_ = dict(Kp=8.0, Ki=20.0, Kd=0.05, Tf=0.05, u_min=-2.0, u_max=12.0)
    h, stop = 0.01, 2.0
    reference = sampled_pid_loop(h, round(stop / h), anti_windup=anti_windup, **gains_)
    result = run_fmus(
        fmu_dir,
        "pid",
        h,
        stop,
        {**{f"controller.{k}": v for k, v in gains_.items()}, "controller.anti_windup": anti_windup},
    )
    assert np.sum(reference[:, 3] == 12.0) > 10  # saturated for a while
    for column, name in enumerate(["plant.x1", "plant.x2", "controller.u"], 1):
        scale = max(1.0, float(np.max(np.abs(reference[:, column]))))
        assert np.max(np.abs(result[name] - reference[:, column])) < SAMPLED_BOUND * scale, name
    # The case exercises the setting: while saturated high, the integral holds with anti-windup
    # and keeps growing without it.
    pushing = reference[1:, 5] > 0  # saturated on the side the error pushes to
    growth = np.diff(reference[:, 4])[pushing]
    assert len(growth) > 10 and (np.all(growth == 0.0) if anti_windup else np.all(growth > 0.0))


def continuous_fl_loop(times, scaling, epsilon, L1, L2, k_e):
    """The loop with u evaluated continuously (no hold): states x1, x2, xhat1, xhat2."""
    l1, l2 = gains(epsilon, L1, L2, scaling)

    def rhs(t, z):
        yr, dyr, d = signals(t)
        u = fl_law(z[2], z[3], yr, dyr, k_e)
        return [*plant(z[:2], u, d, DA, B, GAMMA), *observer(z[2:], z[1], u, l1, l2)]

    solution = solve_ivp(
        rhs, (times[0], times[-1]), np.zeros(4), t_eval=times, method="LSODA", rtol=1e-10, atol=1e-12, max_step=0.01
    )
    assert solution.success, solution.message
    return solution.y


def test_fl_loop_approaches_the_continuous_loop_to_first_order(fmu_dir):
    """README: at step 0.001 y stays within 2e-4 of the continuous reference for t >= 1 s (the
    observer on its automatic ETDRK4 step), and the error halves with the step. The paper loop
    over 6 s here (tests/test_master.py checks the 20 s; measured 1.95e-4 there)."""
    scaling, design, parameters = "paper", TABLE2, {}
    errors = []
    for h in (0.002, 0.001):
        result = run_fmus(fmu_dir, "fl", h, 6.0, parameters)
        every = round(0.01 / h)
        sampled = result["time"][::every]
        reference = continuous_fl_loop(sampled, scaling, **design)
        late = sampled >= 1.0
        errors.append(np.max(np.abs(result["plant.y"][::every] - reference[1])[late]))
    assert errors[1] < 2e-4, errors
    assert 1.6 < errors[0] / errors[1] < 2.6, errors
