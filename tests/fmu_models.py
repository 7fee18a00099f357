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



def _iepb_vars() -> tuple[Var, ...]:
    """The C IEPB's variables: inputs, outputs, then its parameters (docs/parameters.md defaults)."""
    params = (("U_supply", 12.0, "V"), ("R_a", 0.465, "ohm"), ("L_a", 1.0e-4, "H"), ("K_emf", 9.947e-3, ""),
              ("K_m", 9.947e-3, ""), ("J_m", 7.3e-6, ""), ("b_v", 3.0e-6, ""), ("T_fc", 1.0e-3, ""),
              ("T_fmax", 1.5e-3, ""), ("omega_s", 10.0, "rad/s"), ("delta_s", 2.0, "1"), ("N", 150.0, "1"),
              ("pitch", 2.0e-3, ""), ("r_screw", 5.0e-3, ""), ("mu_screw", 0.25, "1"), ("c_v", 1.5e3, ""),
              ("theta_L", 47.0, "rad"), ("k_brake", 1.45e7, ""), ("b_brake", 1.0e3, ""), ("theta_stop", -3.0, "rad"),
              ("V_diode", 0.7, "V"), ("h_max", 1.0e-6, "s"))
    outs = (("phi_m", "rad"), ("omega_m", "rad/s"), ("i_m", "A"), ("F_clamp", "N"), ("stage", "1"))
    return (Var("u_pwm", 0, "input", 0.0), *(Var(n, 1 + k, "output", unit=u) for k, (n, u) in enumerate(outs)),
            *(Var(n, 10 + k, "parameter", x, "tunable", unit=u) for k, (n, x, u) in enumerate(params)),
            Var("bridge_on", 100, "input", False))


IEPB_C = CModel(identifier="IepbC", name="IepbC", variables=_iepb_vars(), units=("rad", "rad/s", "A", "N", "V", "ohm",
                                                                                  "H", "s", "1"), code=r"""
#include <math.h>
/* state beyond the outputs: v[1] angle, v[2] speed, v[3] current; m->b[8] stuck, m->b[9] the bridge's current is off */
enum { U=0, TH=1, W=2, I=3, F=4, STAGE=5, US=10, RA, LA, KE, KM, JM, BV, TFC, TFMAX, WS, DS, NG, PITCH, RS, MU, CV,
       THL, KB, BB, THSTOP, VD, HMAX };
typedef struct { double alpha, phi, c, bt; } D;
static D derived(const double *v) {
    D d; d.alpha = atan(v[PITCH] / (2 * M_PI * v[RS])); d.phi = atan(v[MU]); d.c = v[PITCH] / (2 * M_PI * v[NG]);
    double ca = v[NG] * cos(d.alpha); d.bt = v[BV] + v[CV] * v[RS] * v[RS] / (ca * ca); return d;
}
static double force(const double *v, const D *d, double th, double w) {     /* eq. 14-19, F >= 0 */
    if (th <= v[THL]) return 0.0;
    double f = v[KB] * d->c * (th - v[THL]) + v[BB] * d->c * w; return f > 0 ? f : 0.0;
}
static double fric(const double *v, double w, int dir) {                   /* eq. 2 (Stribeck) */
    double x = fabs(w) / v[WS];
    return dir * (v[TFC] + (v[TFMAX] - v[TFC]) * exp(v[DS] == 2.0 ? -x * x : -pow(x, v[DS])));
}
static double load(const double *v, const D *d, double f, int dir) {        /* eq. 10-13 */
    return f * v[RS] * tan(d->alpha + dir * d->phi) / v[NG];
}
static void model_init(M *m) { set_starts(m); m->b[8] = true; m->b[9] = true; }
/* one moving substep: RK4 on (i, w, th) with the direction of motion dir held */
static void deriv(const double *v, const D *d, double volts, int dir, bool off, const double *x, double *dx) {
    double f = force(v, d, x[2], x[1]);
    dx[0] = off ? 0.0 : (volts - v[RA] * x[0] - v[KE] * x[1]) / v[LA];  /* off: open bridge, no current */
    dx[1] = (v[KM] * x[0] - fric(v, x[1], dir) - d->bt * x[1] - load(v, d, f, dir)) / v[JM];
    dx[2] = x[1];
}
static int model_step(M *m, double t, double hc) {
    double *v = m->v; D d = derived(v);
    int n = (int)ceil(hc / v[HMAX] - 1e-9); double h = hc / n;
    bool on = m->b[0];
    for (int k = 0; k < n; k++) {
        double i = v[I];
        double volts = on ? v[U] * v[US] : (i > 0 ? -(v[US] + 2 * v[VD]) : i < 0 ? (v[US] + 2 * v[VD]) : 0.0);
        if (!on && i == 0.0) m->b[9] = true; else m->b[9] = false;
        if (m->b[8]) {                                          /* standing: the current alone */
            double f = force(v, &d, v[TH], 0.0), tm;
            if (!m->b[9]) {
                double iinf = volts / v[RA], i1 = iinf + (i - iinf) * exp(-h * v[RA] / v[LA]);
                if (!on && i * i1 <= 0) i1 = 0.0;
                v[I] = i1;
            }
            tm = v[KM] * v[I];
            double lo = load(v, &d, f, -1) - v[TFMAX], hi = load(v, &d, f, +1) + v[TFMAX];
            if (tm > hi) { m->b[8] = false; v[W] = 0.0; m->b[10] = true; }
            else if (tm < lo && v[TH] > v[THSTOP]) { m->b[8] = false; v[W] = 0.0; m->b[10] = false; }
            continue;
        }
        int dir = m->b[10] ? 1 : -1;
        double x[3] = {v[I], v[W], v[TH]}, k1[3], k2[3], k3[3], k4[3], y[3];
        bool off = !on && v[I] == 0.0;
        deriv(v, &d, volts, dir, off, x, k1);
        for (int j = 0; j < 3; j++) y[j] = x[j] + 0.5 * h * k1[j];
        deriv(v, &d, volts, dir, off, y, k2);
        for (int j = 0; j < 3; j++) y[j] = x[j] + 0.5 * h * k2[j];
        deriv(v, &d, volts, dir, off, y, k3);
        for (int j = 0; j < 3; j++) y[j] = x[j] + h * k3[j];
        deriv(v, &d, volts, dir, off, y, k4);
        for (int j = 0; j < 3; j++) y[j] = x[j] + h / 6 * (k1[j] + 2 * k2[j] + 2 * k3[j] + k4[j]);
        if (!on && x[0] * y[0] <= 0) y[0] = 0.0;                /* open bridge: the diodes stop the current at 0 */
        if (y[1] * dir <= 0) {                                   /* the shaft stops inside the substep: stick */
            double s = x[1] / (x[1] - y[1]);
            y[2] = x[2] + 0.5 * x[1] * s * h; y[1] = 0.0; m->b[8] = true;
        }
        if (y[2] <= v[THSTOP] && dir < 0) { y[2] = v[THSTOP]; y[1] = 0.0; m->b[8] = true; }
        v[I] = y[0]; v[W] = y[1]; v[TH] = y[2];
        if (!isfinite(v[TH]) || !isfinite(v[I])) FAIL("the IEPB state is not finite at t = %g s", t);
    }
    v[F] = force(v, &d, v[TH], v[W]);
    int contact = v[TH] > v[THL];
    double st;
    if (m->b[8]) st = contact ? (v[STAGE] == 3.0 ? 3.0 : 2.0) : 0.0;
    else st = m->b[10] ? (contact ? 2.0 : 1.0) : (contact ? 3.0 : 4.0);
    v[STAGE] = st;
    return 0;
}
""")

__all__ = ["FIRST_ORDER", "FIRST_ORDER_C", "IEPB_C", "IEPB_WRAPPED"]
