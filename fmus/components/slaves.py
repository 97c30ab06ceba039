"""The six pythonfmu co-simulation slaves of the suite.

Each class declares its variables once (`VARIABLES`, with units and descriptions) and which
outputs feed straight through from which inputs (`FEEDTHROUGH`); the build reads both to write
a complete modelDescription.xml. The equations come from `equations.py` beside this file.

Error handling follows what pythonfmu can express without killing the instance: a Python
exception becomes fmi2Fatal (and a reset after it crashes), so nothing here raises. A bad value
is logged at Error level when it is set or checked; fmi2ExitInitializationMode then logs the
refusal again at Error level unless it found the problem itself, which the build's C shim
(fmus/shim/pythonfmu_shim.c) turns into fmi2Error. A host that steps anyway gets fmi2Discard
from the next fmi2DoStep with a message naming the component, the variable and the time; so
does a step whose state turns non-finite.
"""

import math
import random

from pythonfmu import Boolean, Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real, String
from pythonfmu.default_experiment import DefaultExperiment
from pythonfmu.enums import Fmi2Initial, Fmi2Status

from . import equations as eq
from . import problem, variables

PARAMETER, INPUT, OUTPUT = variables.PARAMETER, variables.INPUT, variables.OUTPUT


_TYPES = ((bool, Boolean), (int, Integer), (float, Real), (str, String))


def _fmi_type(start):
    for python_type, fmi_type in _TYPES:
        if isinstance(start, python_type):
            return fmi_type
    raise TypeError(f"no FMI type for start value {start!r}")


class CstrComponent(Fmi2Slave):
    """Common machinery: declared variables, fast Real access, validation, failure reporting."""

    VARIABLES: tuple = ()
    FEEDTHROUGH: dict = {}  # output name -> names of the inputs it depends on directly
    author = "cstr-cosim"
    license = "MIT"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.default_experiment = DefaultExperiment(start_time=0.0, stop_time=20.0, step_size=0.001)
        self.start_time = 0.0
        self.problem = None  # why this instance refuses to step, once it does
        self.errors_logged = 0  # Error messages so far: exit_initialization_mode logs one when it refuses
        self.params_changed = True
        self.running = False  # outputs follow the inputs from exitInitializationMode on
        self.initializing = False  # in Initialization Mode outputs are computed when read
        self._names = {}
        self._settable = {}
        for var in self.VARIABLES:
            setattr(self, var.name, var.start)
            fmi_type = _fmi_type(var.start)
            if var.causality == OUTPUT:
                options = dict(
                    causality=Fmi2Causality.output,
                    variability=Fmi2Variability.continuous,
                    initial=Fmi2Initial.calculated,
                )
            elif var.causality == INPUT:
                options = dict(causality=Fmi2Causality.input, variability=Fmi2Variability.continuous)
            else:
                variability = Fmi2Variability.fixed if var.fixed or fmi_type is not Real else Fmi2Variability.tunable
                options = dict(causality=Fmi2Causality.parameter, variability=variability)
            self.register_variable(fmi_type(var.name, description=var.description, **options))
            vr = len(self.vars) - 1
            self._names[vr] = var.name
            if var.causality != OUTPUT:
                self._settable[vr] = var.causality

    # --- FMI access -------------------------------------------------------------------------

    def get_real(self, vrs):
        if self.initializing:
            self.compute_initial_outputs()
        values, names = self.__dict__, self._names
        return [values[names[vr]] for vr in vrs]

    def set_real(self, vrs, values):
        state, names, settable = self.__dict__, self._names, self._settable
        for vr, value in zip(vrs, values, strict=True):
            kind = settable.get(vr)
            if kind is None:
                self.reject(f"variable {names.get(vr, vr)!s} (valueReference {vr}) cannot be set")
            elif value - value != 0.0:  # NaN or infinite
                self.reject(f"{kind} {names[vr]} = {value!r} is not finite")
            else:
                state[names[vr]] = value
                if kind == PARAMETER:
                    self.params_changed = True
        if self.running:
            self.update_outputs()

    def set_integer(self, vrs, values):
        super().set_integer(vrs, values)
        self.params_changed = True

    def set_string(self, vrs, values):
        super().set_string(vrs, values)
        self.params_changed = True

    def set_boolean(self, vrs, values):
        super().set_boolean(vrs, values)
        self.params_changed = True

    def reject(self, message):
        """Record the first reason this instance cannot run, and log it at Error level."""
        if self.problem is None:
            self.problem = message
        self.error(f"{type(self).__name__} '{self.instance_name}': {message}")

    def error(self, message):
        """Log at Error level. pythonfmu passes the text as the printf format: a literal % is doubled."""
        self.errors_logged += 1
        self.log(message.replace("%", "%%"), Fmi2Status.error)

    # --- life cycle ---------------------------------------------------------------------------

    def setup_experiment(self, start_time, stop_time, tolerance):
        self.start_time = start_time

    def enter_initialization_mode(self):
        self.initializing = True

    def exit_initialization_mode(self):
        """Leave Initialization Mode; a refusal is an Error message logged during this call
        (the shim in front of pythonfmu turns it into fmi2Error), repeating the reason when it
        was found earlier (when the value was set, or an output read in Initialization Mode)."""
        errors = self.errors_logged
        self.initializing = False
        self.compute_initial_outputs()
        if self.problem is None:
            self.running = True
        elif self.errors_logged == errors:
            self.error(f"{type(self).__name__} '{self.instance_name}': {self.problem}")

    def compute_initial_outputs(self):
        """States and outputs at the start time from the current parameters and inputs. FMI 2.0
        lets an importer read calculated outputs in Initialization Mode (libcosim does, to
        propagate initial values along connections), so they are computed when read there."""
        self.check_parameters()
        if self.problem is None:
            self.initialize(self.start_time)
            self.update_outputs()

    def check_parameters(self):
        if self.params_changed:
            self.params_changed = False
            for var in self.VARIABLES:
                value = getattr(self, var.name)
                if var.causality != PARAMETER or isinstance(value, (str, bool)):
                    continue
                if not math.isfinite(value):
                    self.reject(f"parameter {var.name} = {value!r} is not finite")
                elif (var.min is not None and value < var.min) or (var.max is not None and value > var.max):
                    self.reject(
                        f"parameter {var.name} = {value!r} is outside its range {problem.value_range(var.min, var.max)}"
                    )
            if self.problem is None:
                message = self.validate()
                if message:
                    self.reject(message)

    def do_step(self, current_time, step_size):
        if self.params_changed:
            self.check_parameters()
        if self.problem is not None:
            self.error(
                f"{type(self).__name__} '{self.instance_name}' refuses the step at "
                f"t = {current_time:.9g}: {self.problem}"
            )
            return False
        try:
            message = self.advance(current_time, step_size)
        except (ArithmeticError, ValueError) as error:
            message = f"{type(error).__name__}: {error}"
        if message:
            self.reject(f"step from t = {current_time:.9g} to {current_time + step_size:.9g} failed: {message}")
            return False
        return True

    # --- what each component defines ------------------------------------------------------

    def validate(self):
        """Return a message naming the first invalid parameter, or None."""
        return None

    def initialize(self, start_time):
        """Set the states and outputs at the start time from the parameters."""

    def update_outputs(self):
        """Recompute outputs that feed straight through from the inputs."""

    def advance(self, t, h):
        """Advance the states from t to t + h; return a failure message or None."""
        return None


def _non_finite(**values):
    """Message naming the first non-finite value, or None."""
    for name, value in values.items():
        if not math.isfinite(value):
            return f"state {name} became non-finite ({value!r})"
    return None


class CSTRPlant(CstrComponent):
    """Nonlinear dimensionless CSTR (paper eqs. 4-5); y = x2 is the measured temperature."""

    description = "Dimensionless nonlinear CSTR: concentration x1, temperature x2 = y; input u, disturbance d."
    VARIABLES = variables.CSTR_PLANT
    FEEDTHROUGH = {"y": (), "x1": (), "x2": ()}

    def validate(self):
        if self.gamma <= 0.0:
            return f"parameter gamma = {self.gamma!r} must be > 0"
        return None

    def initialize(self, start_time):
        self.x1, self.x2 = self.x1_0, self.x2_0
        self.noise = random.Random(self.noise_seed)  # standard library: runs in any host
        self.y = self.measure(self.x2)

    def measure(self, x2):
        """The sensor: x2 plus Gaussian noise drawn once per communication point."""
        return x2 + self.noise_std * self.noise.gauss(0.0, 1.0) if self.noise_std > 0.0 else x2

    def advance(self, t, h):
        x1, x2 = eq.rk4_plant(self.x1, self.x2, self.u, self.d, self.Da, self.b, self.gamma, h, self.nsub)
        if x1 - x1 != 0.0 or x2 - x2 != 0.0:  # NaN or infinite
            return _non_finite(x1=x1, x2=x2)
        self.x1, self.x2 = x1, x2
        self.y = self.measure(x2)
        return None


def _observer_problem(observer):
    """The refusals both observers make, in their words: epsilon, scaling, gamma."""
    if not observer.epsilon > 0.0:
        return f"parameter epsilon = {observer.epsilon!r} must be > 0"
    if observer.scaling not in eq.SCALINGS:
        return f"parameter scaling = {observer.scaling!r} must be one of {', '.join(eq.SCALINGS)}"
    if observer.gamma <= 0.0:
        return f"parameter gamma = {observer.gamma!r} must be > 0"
    return None


class HighGainObserver(CstrComponent):
    """High-gain observer (paper eqs. 29-30) on the nominal model, gains l_i from epsilon."""

    description = "High-gain observer of the CSTR: nominal model copy plus injection (l1, l2)*(y - xhat2)."
    VARIABLES = variables.HIGH_GAIN_OBSERVER
    FEEDTHROUGH = {"xhat1": (), "xhat2": ()}

    def validate(self):
        message = _observer_problem(self)
        if message:
            return message
        self.l1, self.l2 = eq.observer_gains(self.epsilon, self.L1, self.L2, self.scaling)
        self.plan_step, self.plan = None, None  # the gains changed: plan the next step anew
        return None

    def initialize(self, start_time):
        self.xhat1, self.xhat2 = self.xhat1_0, self.xhat2_0

    def advance(self, t, h):
        if h != self.plan_step:
            self.plan_step, self.plan = h, eq.observer_plan(h, self.l1, self.l2, self.nsub)
        xh1, xh2 = eq.advance_observer(
            self.xhat1,
            self.xhat2,
            self.y,
            self.u,
            self.Da,
            self.b,
            self.gamma,
            self.l1,
            self.l2,
            h,
            self.nsub,
            self.plan,
        )
        if xh1 - xh1 != 0.0 or xh2 - xh2 != 0.0:  # NaN or infinite
            return _non_finite(xhat1=xh1, xhat2=xh2)
        self.xhat1, self.xhat2 = xh1, xh2
        return None


class ExtendedHighGainObserver(CstrComponent):
    """Extended high-gain observer (Khalil and Praly 2014): the HGO plus sigmahat, the estimate
    of the lumped uncertainty sigma in the measured state's equation (docs/model.md).

    Not a subclass of HighGainObserver: pythonfmu picks an FMU's class by the longest MRO, so
    every slave sits at the same depth."""

    description = (
        "Extended high-gain observer of the CSTR: the HGO plus sigmahat, the lumped uncertainty "
        "of the measured state's equation, sigmahat' = l3*(y - xhat2)."
    )
    VARIABLES = variables.EXTENDED_HIGH_GAIN_OBSERVER
    FEEDTHROUGH = {"xhat1": (), "xhat2": (), "sigmahat": ()}

    def validate(self):
        message = _observer_problem(self)
        if message:
            return message
        self.l1, self.l2, self.l3 = eq.extended_observer_gains(self.epsilon, self.L1, self.L2, self.L3, self.scaling)
        self.plan_step, self.plan = None, None  # the gains changed: count the substeps anew
        return None

    def initialize(self, start_time):
        self.xhat1, self.xhat2, self.sigmahat = self.xhat1_0, self.xhat2_0, self.sigmahat_0

    def advance(self, t, h):
        if h != self.plan_step:
            self.plan_step, self.plan = h, eq.extended_observer_substeps(h, self.l1, self.l2, self.l3, self.nsub)
        xh1, xh2, sh = eq.rk4_extended_observer(
            self.xhat1,
            self.xhat2,
            self.sigmahat,
            self.y,
            self.u,
            self.Da,
            self.b,
            self.gamma,
            self.l1,
            self.l2,
            self.l3,
            h,
            self.plan,
        )
        if xh1 - xh1 != 0.0 or xh2 - xh2 != 0.0 or sh - sh != 0.0:  # NaN or infinite
            return _non_finite(xhat1=xh1, xhat2=xh2, sigmahat=sh)
        self.xhat1, self.xhat2, self.sigmahat = xh1, xh2, sh
        return None


class FLController(CstrComponent):
    """Feedback-linearizing tracking law on the estimates (paper eqs. 26-28); u feeds through."""

    description = (
        "Feedback-linearization controller u = xhat2 + b*Da*(1-xhat1)*phi(xhat2) + dyr - k_e*(xhat2 - yr) - sigmahat."
    )
    VARIABLES = variables.FL_CONTROLLER
    FEEDTHROUGH = {"u": ("xhat1", "xhat2", "yr", "dyr", "sigmahat")}

    def validate(self):
        if self.u_min > self.u_max:
            return f"parameters u_min = {self.u_min!r} > u_max = {self.u_max!r} (u_min <= u_max required)"
        if self.gamma <= 0.0:
            return f"parameter gamma = {self.gamma!r} must be > 0"
        return None

    def update_outputs(self):
        if self.problem is None:
            try:
                self.u = eq.fl_control(
                    self.xhat1,
                    self.xhat2,
                    self.yr,
                    self.dyr,
                    self.Da,
                    self.b,
                    self.gamma,
                    self.k_e,
                    self.u_min,
                    self.u_max,
                    self.sigmahat,
                )
            except (ArithmeticError, ValueError) as error:
                self.reject(f"control law failed at xhat = ({self.xhat1!r}, {self.xhat2!r}): {error}")


class PIDController(CstrComponent):
    """PID baseline on the measured output, derivative filter Tf, clamping anti-windup."""

    description = "PID controller u = Kp*e + Ki*int(e) + Kd*de_f/dt on e = yr - y, filtered derivative, anti-windup."
    VARIABLES = variables.PID_CONTROLLER
    FEEDTHROUGH = {"u": ("y", "yr")}

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.integral = 0.0
        self.e_filtered = 0.0
        self.saturation = 0

    def validate(self):
        if self.u_min > self.u_max:
            return f"parameters u_min = {self.u_min!r} > u_max = {self.u_max!r} (u_min <= u_max required)"
        return None

    def initialize(self, start_time):
        self.integral = 0.0
        self.e_filtered = self.yr - self.y  # no derivative kick at the start

    def update_outputs(self):
        if self.problem is None:
            self.u, self.saturation = eq.pid_output(
                self.yr - self.y,
                self.integral,
                self.e_filtered,
                self.Kp,
                self.Ki,
                self.Kd,
                self.Tf,
                self.u_min,
                self.u_max,
            )

    def advance(self, t, h):
        self.integral, self.e_filtered = eq.pid_advance(
            self.yr - self.y, self.integral, self.e_filtered, self.saturation, self.Ki, self.Tf, h, self.anti_windup
        )
        message = _non_finite(integral=self.integral)
        if message:
            return message
        self.update_outputs()
        return None


class Signals(CstrComponent):
    """Reference yr(t) with its analytic derivative, optional steps, and the disturbance d(t)."""

    description = "Reference yr = base + A*sin(w*t) (base: offset, then a step schedule), dyr/dt, disturbance d."
    VARIABLES = variables.SIGNALS
    FEEDTHROUGH = {"yr": (), "dyr": (), "d": ()}

    def validate(self):
        try:
            self.steps = eq.parse_steps(self.yr_steps)
        except ValueError as error:
            return f"parameter yr_steps: {error}"
        return None

    def initialize(self, start_time):
        self.evaluate(start_time)

    def evaluate(self, t):
        self.yr, self.dyr = eq.reference(t, self.yr_offset, self.yr_amplitude, self.yr_omega, self.steps)
        self.d = eq.disturbance(t, self.d_amplitude, self.d_omega)

    def advance(self, t, h):
        self.evaluate(t + h)
        return None


SLAVES = {
    cls.__name__: cls
    for cls in (CSTRPlant, HighGainObserver, FLController, Signals, PIDController, ExtendedHighGainObserver)
}
