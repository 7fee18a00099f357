"""The models of the test FMUs (built by tests/fmu_builders.py), each from its equations.

- FIRST_ORDER (pythonfmu, FMI 2.0) and FIRST_ORDER_C (C, FMI 3.0): a motor whose speed follows
  the duty through a first-order lag, tau w' = K u - w (u = duty with the bridge on, else 0), its
  angle the integral: stepped exactly, so the analytic step response is the test's reference.
  `fail_at` makes doStep fail (with a log message) from that time on.
- IEPB_WRAPPED (pythonfmu, FMI 2.0): the bench's own IEPB model (hil.plant.iepb) inside an FMU.
  NOT an independent implementation: it tests the FMU path (FMPy, the slave, the mapping, the
  sensors) against `actuator = "iepb"` with the physics held equal.
- IEPB_C (C, FMI 3.0): the IEPB's physics written again from docs/parameters.md (eq. 1-19), in
  C, with its own integrator (RK4 on a fine fixed substep, stick/slip by the friction band): an
  independent implementation.
"""

from __future__ import annotations

from tests.fmu_builders import CModel, Var

FIRST_ORDER = '''
import math
from pythonfmu import Boolean, Fmi2Causality, Fmi2Slave, Fmi2Variability, Real, String
from pythonfmu.enums import Fmi2Status


class FirstOrder(Fmi2Slave):
    author = "brake-hil tests"
    description = "tau w' = K u - w, phi' = w"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.u_pwm = 0.0
        self.bridge_on = False
        self.phi_m = 0.0
        self.omega_m = 0.0
        self.i_m = 0.0
        self.K = 1000.0
        self.tau = 0.05
        self.fail_at = 1e9
        self.label = "first order"
        self.register_variable(Real("u_pwm", causality=Fmi2Causality.input))
        self.register_variable(Boolean("bridge_on", causality=Fmi2Causality.input,
                                       variability=Fmi2Variability.discrete))
        self.register_variable(Real("phi_m", causality=Fmi2Causality.output))
        self.register_variable(Real("omega_m", causality=Fmi2Causality.output))
        self.register_variable(Real("i_m", causality=Fmi2Causality.output))
        self.register_variable(Real("K", causality=Fmi2Causality.parameter, variability=Fmi2Variability.tunable))
        self.register_variable(Real("tau", causality=Fmi2Causality.parameter, variability=Fmi2Variability.tunable))
        self.register_variable(Real("fail_at", causality=Fmi2Causality.parameter,
                                    variability=Fmi2Variability.tunable))
        self.register_variable(String("label", causality=Fmi2Causality.parameter,
                                      variability=Fmi2Variability.fixed))

    def do_step(self, current_time, step_size):
        if current_time + 1e-12 >= self.fail_at:
            self.log(f"winding model diverged at t = {current_time:.4f} s", Fmi2Status.error)
            return False
        u = self.u_pwm if self.bridge_on else 0.0
        w_ss = self.K * u
        a = math.exp(-step_size / self.tau)
        self.phi_m += w_ss * step_size + (self.omega_m - w_ss) * self.tau * (1.0 - a)
        self.omega_m = w_ss + (self.omega_m - w_ss) * a
        self.i_m = 0.01 * w_ss
        return True
'''

FIRST_ORDER_C = CModel(
    identifier="FirstOrder3",
    name="FirstOrder3",
    variables=(Var("u_pwm", 0, "input", 0.0), Var("phi_m", 1, "output", unit="rad"),
               Var("omega_m", 2, "output", unit="rad/s"), Var("K", 3, "parameter", 1000.0, "tunable"),
               Var("tau", 4, "parameter", 0.05, "tunable", unit="s"),
               Var("fail_at", 5, "parameter", 1e9, "tunable", unit="s"), Var("screw.mu", 6, "parameter", 0.25, "tunable"),
               Var("bridge_on", 100, "input", False)),
    code=r"""
#include <math.h>
static void model_init(M *m) { set_starts(m); }
static int model_step(M *m, double t, double h) {
    double *v = m->v;
    if (t + 1e-12 >= v[5]) FAIL("winding model diverged at t = %.4f s", t);
    double u = m->b[0] ? v[0] : 0.0, wss = v[3] * u, a = exp(-h / v[4]);
    v[1] += wss * h + (v[2] - wss) * v[4] * (1.0 - a);
    v[2] = wss + (v[2] - wss) * a;
    return 0;
}
""")

IEPB_WRAPPED = '''
from pythonfmu import Boolean, Fmi2Causality, Fmi2Slave, Fmi2Variability, Real, Integer

from hil.plant.base import PlantInput
from hil.plant.iepb import IepbParams, IepbPlant


class IepbWrapped(Fmi2Slave):
    author = "brake-hil tests"
    description = "the bench's own IEPB model inside an FMU (not independent)"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.u_pwm = 0.0
        self.bridge_on = False
        self.phi_m = self.omega_m = self.i_m = self.F_clamp = 0.0
        self.stage = 0
        self.mu_screw = 0.25
        self.U_supply = 12.0
        self._plant = None
        for n in ("u_pwm",):
            self.register_variable(Real(n, causality=Fmi2Causality.input))
        self.register_variable(Boolean("bridge_on", causality=Fmi2Causality.input,
                                       variability=Fmi2Variability.discrete))
        for n in ("phi_m", "omega_m", "i_m", "F_clamp"):
            self.register_variable(Real(n, causality=Fmi2Causality.output))
        self.register_variable(Integer("stage", causality=Fmi2Causality.output, variability=Fmi2Variability.discrete))
        for n in ("mu_screw", "U_supply"):
            self.register_variable(Real(n, causality=Fmi2Causality.parameter, variability=Fmi2Variability.tunable))

    def exit_initialization_mode(self):
        self._plant = IepbPlant(IepbParams(screw_friction=self.mu_screw, supply_voltage=self.U_supply))

    def do_step(self, current_time, step_size):
        p = self._plant
        if p.params.supply_voltage != self.U_supply or p.params.screw_friction != self.mu_screw:
            p.set_params(supply_voltage=self.U_supply, screw_friction=self.mu_screw)
        s = p.step(PlantInput(duty=self.u_pwm, enable=bool(self.bridge_on)), step_size)
        self.phi_m, self.omega_m, self.i_m, self.F_clamp, self.stage = (s.shaft_angle, s.speed, s.current,
                                                                        s.clamp_force, s.stage)
        return True
'''

__all__ = ["FIRST_ORDER", "FIRST_ORDER_C", "IEPB_WRAPPED"]
