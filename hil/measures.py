"""The metrics a run is judged by, declared up front with unit and meaning (as OpenHTF
measurements are): profiles name them in their verdicts, `hil.bench.metrics` computes them.

Kept apart from the computation so that the profile loader, which every process reads,
needs no part of the bench.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass


@dataclass(frozen=True)
class MetricDef:
    name: str
    unit: str
    dimension: str | None  # for parsing verdict limits; None = dimensionless/count
    description: str
    #: (role, field) whose DBC value table labels the metric's values (`equals = "SENSOR_TIMEOUT"`)
    labels: tuple[str, str] | None = None
    #: the roles the metric is measured from beyond command, sensors and request (always there); an
    #: entry "force|truth" is either of them. A role the ECU does not have (`present = false`): not
    #: measured, and a verdict on it is refused when the profile loads
    needs: tuple[str, ...] = ()
    #: how the metric is measured without a role (docs/profile-reference.md; the description, which the
    #: verdicts in the logs carry, stays as it was)
    without: str = ""
    #: "number" (judged by min/max/equals) or "dtcs" (a list of DTC codes, judged by includes/excludes)
    kind: str = "number"

    def missing(self, present: Callable[[str], bool]) -> str | None:
        """The first need no present role meets ("force or truth"), or None."""
        for need in self.needs:
            alternatives = need.split("|")
            if not any(present(r) for r in alternatives):
                return " or ".join(alternatives)
        return None


def _m(name: str, unit: str, dimension: str | None, description: str,
       labels: tuple[str, str] | None = None, needs: tuple[str, ...] = (), kind: str = "number"
       ) -> tuple[str, MetricDef]:
    without = TRUTH_FORCE if needs == FORCE else INFERRED_CUT if name in _FROM_THE_CUT else ""
    return name, MetricDef(name, unit, dimension, description, labels, needs, without, kind)


#: the clamp force: the force sensor's, or the plant truth's where the ECU has no force sensor
FORCE = ("force|truth",)
STATUS = ("status",)
TRUTH_FORCE = "no force sensor: PLANT_Truth's force"
INFERRED_CUT = ("no status frame: the power cut is the first command at duty 0 after driving, the duty "
                "staying 0 for 50 ms")
_FROM_THE_CUT = ("power_cut_time", "force_hold_drift", "angle_hold_drift")


METRICS: dict[str, MetricDef] = dict([
    _m("final_angle_error", "rad", "angle", "measured angle minus target at the end of the apply/hold phase"),
    _m("overshoot", "rad", "angle", "peak angle beyond the target during the apply/hold phase (0 if never beyond)"),
    _m("settling_time", "s", "time", "apply request to the last entry into the 2 % band around the target"),
    _m("rise_time", "s", "time", "10-90 % rise time of the angle, from its value at the apply request to the target"),
    _m("time_to_contact", "s", "time", "apply request to the first clamp force above 50 N (gap cleared)",
       needs=FORCE),
    _m("power_cut_time", "s", "time", "apply request to the ECU entering HOLD (motor power cut)"),
    _m("full_duty_time", "s", "time", "apply request to the first command below full duty after the motor was "
       "driven at full duty (the end of the full-power phase)"),
    _m("first_brake_span", "s", "time", "length of the first run of duty-0 commands (bridge on: braking) after the "
       "full-power phase of the apply"),
    _m("peak_current", "A", "current", "largest |motor current| in the run"),
    _m("peak_speed", "rad/s", "speed", "largest |motor speed| (plant truth)", needs=("truth",)),
    _m("final_force", "N", "force", "clamp force at the end of the apply/hold phase", needs=FORCE),
    _m("force_hold_drift", "N", "force", "clamp force change from 50 ms after the power cut to the end of the hold",
       needs=FORCE),
    _m("angle_hold_drift", "rad", "angle", "angle change from 50 ms after the power cut to the end of the hold"),
    _m("release_final_angle", "rad", "angle", "measured angle at the end of the run after a release"),
    _m("release_time", "s", "time", "release request to the ECU back in IDLE", needs=STATUS),
    _m("release_final_force", "N", "force", "clamp force at the end of the run after a release",
       needs=FORCE),
    _m("final_torque", "Nm", "torque", "brake torque 2·mu·Fc·R_eff from the measured clamp force at the end of the apply phase",
       needs=FORCE),
    _m("torque_rms_error", "Nm", "torque", "RMS of demand minus brake torque over the demand", needs=FORCE),
    _m("torque_max_error", "Nm", "torque", "largest |demand - brake torque| over the demand", needs=FORCE),
    _m("torque_overshoot", "%", "ratio", "worst overshoot of the brake torque over the rising steps of the demand, of the step size",
       needs=FORCE),
    _m("torque_rise_time", "s", "time", "mean 10-90 % rise time of the brake torque over the rising steps",
       needs=FORCE),
    _m("torque_time_to_target", "s", "time", "mean time from a rising step to the torque first reaching it",
       needs=FORCE),
    _m("torque_settling_time", "s", "time", "mean time from a rising step into +-2 % of the step size for good",
       needs=FORCE),
    _m("torque_steady_state_error", "Nm", "torque", "demand minus torque at the end of the last rising step",
       needs=FORCE),
    _m("torque_steps", "1", None, "rising steps of the demand the step figures are taken over", needs=FORCE),
    _m("ecu_faults", "1", None, "ECU_Status frames reporting state FAULT", needs=STATUS),
    _m("e2e_rejected_bench", "1", None, "frames the bench's own E2E check rejected (stale, repeated, corrupt)"),
    _m("e2e_rejected_ecu", "1", None, "input frames the ECU reports it rejected (ECU_Status.RejectedFrames)",
       needs=STATUS),
    _m("frames_total", "1", None, "frames the bench saw on the bus"),
    _m("frames_unknown", "1", None, "frames with an id no role uses"),
    _m("sensor_frames", "1", None, "PLANT_Sensors frames seen"),
    _m("command_frames", "1", None, "ECU_MotorCommand frames seen"),
    _m("bus_load", "%", "ratio", "bits on the wire (exact stuffing) over run time, at the profile's bitrate"),
    _m("plant_period_p50", "s", "time", "median period of PLANT_Sensors as timestamped on the bus"),
    _m("plant_jitter_p50", "s", "time", "median |period - nominal| of PLANT_Sensors on the bus"),
    _m("plant_jitter_p99", "s", "time", "99th percentile |period - nominal| of PLANT_Sensors on the bus"),
    _m("plant_jitter_max", "s", "time", "largest |period - nominal| of PLANT_Sensors on the bus"),
    _m("ecu_jitter_p99", "s", "time", "99th percentile |period - nominal| of ECU_MotorCommand on the bus"),
    _m("latency_p50", "s", "time", "median PLANT_Sensors -> next ECU_MotorCommand on the bus"),
    _m("latency_p99", "s", "time", "99th percentile PLANT_Sensors -> next ECU_MotorCommand on the bus"),
    # reactions to injected faults ([[faults]]): times from the first fault's start (a process fault: the
    # instant the bench signalled it), in run time
    _m("fault_reaction_time", "s", "time", "first fault's start -> the first ECU_Status with State FAULT",
       needs=STATUS),
    _m("motor_off_time", "s", "time", "first fault's start -> the first ECU_MotorCommand of those at duty 0 or "
       "disabled to the end of the run (motor off for good)"),
    _m("safe_state_time", "s", "time", "first fault's start -> FAULT reported and the motor off, whichever is later",
       needs=STATUS),
    _m("ecu_fault_code", "1", None, "ECU_Status.FaultCode of the first FAULT report of the run (a DBC label in "
       "verdicts: equals = \"SENSOR_TIMEOUT\")", labels=("status", "fault_code"), needs=STATUS),
    _m("plant_cut_time", "s", "time", "the plant's last accepted command -> its duty 0 (command timeout), the "
       "first cut after the first fault's start, by the plant's clock"),
    _m("plant_duty_cuts", "1", None, "times the plant cut the duty for lack of commands during the run"),
    _m("faults_injected", "1", None, "faults of the profile that started during the run"),
    _m("dtcs", "1", None, "the ECU's DTCs with testFailed or confirmedDTC set, read over UDS (0x19 0x02, mask "
       "0xFF) at the end of the run (verdicts: includes = \"C1100-87\", excludes = [...])", kind="dtcs"),
])

#: the bench's own figures (its timing on the bus, the frames it saw, what it injected), shown apart from the
#: device's metrics; the children's loop figures (`<role>_loop_<figure>`, real time) are the bench's too
BENCH_FIGURES = frozenset({"plant_period_p50", "plant_jitter_p50", "plant_jitter_p99", "plant_jitter_max",
                           "ecu_jitter_p99", "latency_p50", "latency_p99", "frames_total", "frames_unknown",
                           "sensor_frames", "command_frames", "bus_load", "faults_injected"})


def is_bench_figure(name: str) -> bool:
    return name in BENCH_FIGURES or "_loop_" in name


def unit_of(name: str) -> str:
    """A metric's unit as the records write it; a loop figure's from its name (`..._s`: s, else a count)."""
    if name in METRICS:
        return METRICS[name].unit
    return "s" if name.endswith("_s") else "1"
