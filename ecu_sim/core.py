"""The virtual ECU's logic, bus-free: state machine, safety monitors, controller dispatch.

States IDLE -> APPLY -> HOLD -> RELEASE -> IDLE, and FAULT from anywhere.
- IDLE: bridge off. An APPLY request with a valid target starts the requested
  (or default) controller: APPLY.
- APPLY: the controller runs on every accepted sensor frame; once it reports
  `done` (target reached, power cut: duty 0 with the bridge shorted, the screw
  self-locks) the ECU enters HOLD. A new target while holding applies again.
- RELEASE: the release controller drives back to the release angle; done -> IDLE.
- FAULT (safe state: bridge off, duty 0, fault code set) on: sensor or force
  stream timeout, request stream timeout, more than `max_e2e_errors` rejected
  frames in a row on one input stream, over-current for longer than
  `overcurrent_time`, implausible sensors (the plausibility monitor below), or a
  target it cannot serve. FAULT never clears by itself. IMPLAUSIBLE_SENSORS
  latches until the ECU restarts (a sensor that contradicted the physics is not
  trusted again); every other fault is left by an OFF request while the sensor
  and force streams are healthy (then IDLE).

Plausibility monitor (angle vs current vs force), over the last `plausibility_window`
of accepted sensor frames (a full window only), FAULT IMPLAUSIBLE_SENSORS when
1. the motor is driven (|duty| >= `plausibility_duty` in every command of the window,
   APPLY or RELEASE) and the angle does not move (span < `plausibility_angle`);
2. the motor is driven so and the current stays below `plausibility_current`;
3. the clamp force changes by more than `plausibility_force` while the angle does
   not move (the force follows the angle; no actuator can clamp without travel);
4. the angle steps faster than `plausibility_speed` from the last plausible sample
   (a spike): the frame is rejected, not controlled on (counted in `implausible_samples`);
   more than `plausibility_samples` such frames in a row is the fault.

Inputs are frames already decoded (physical units) with their counter and CRC
verdict; times are given, never read: the process loop owns the clock.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass

from ecu_sim.controllers.base import Controller, ControlOutput, Measurement
from hil.can.e2e import E2EReceiver
from hil.sections import CONTROLLER_LABELS, EcuSection

# value-table labels of the DBC (numbers are looked up from the DBC by the process)
STATES = ("IDLE", "APPLY", "HOLD", "RELEASE", "FAULT")
FAULTS = ("NONE", "SENSOR_TIMEOUT", "FORCE_TIMEOUT", "REQUEST_TIMEOUT", "E2E_ERRORS", "OVERCURRENT",
          "IMPLAUSIBLE_SENSORS", "TARGET_OUT_OF_RANGE")
MODES = ("OFF", "APPLY", "HOLD", "RELEASE")
#: request Controller label -> controller registry name
CONTROLLER_OF_LABEL = {label: name for name, label in CONTROLLER_LABELS.items()}
LABEL_OF_CONTROLLER = dict(CONTROLLER_LABELS)
ANGLE_TARGETS = ("MOTOR_ANGLE", "SHAFT_ANGLE")
#: the request target types each controller serves (default: angle targets)
TARGET_TYPES_OF = {"cascade": ("BRAKE_TORQUE",), "relay": ("BRAKE_TORQUE",)}


#: faults that only a restart clears (the rest: an OFF request with healthy inputs)
LATCHING_FAULTS = ("IMPLAUSIBLE_SENSORS",)


@dataclass(frozen=True)
class Command:
    duty: float  # fraction, signed
    enable: bool


class EcuCore:
    """One brake ECU. `make_controller(name)` builds a fresh controller by registry name."""

    def __init__(self, settings: EcuSection, make_controller: Callable[[str], Controller], period: float):
        """period: the control period (the plant's frame period), s."""
        self.s = settings
        self.period = period
        self._make = make_controller
        self.state = "IDLE"
        self.fault = "NONE"
        self.fault_time: float | None = None
        self.controller: Controller | None = None
        self.controller_name = "NONE"
        self._controller_key = ""
        self.target = 0.0
        self.target_type = "MOTOR_ANGLE"
        self.command = Command(0.0, False)
        self.internals: dict[str, float] = {}
        self.last_meas: Measurement | None = None
        self._pending: Measurement | None = None
        self._pending_periods = 0
        self.force = 0.0
        self.tracking_error = 0.0
        self.rejected = 0
        self._consecutive_rejects: dict[str, int] = {"sensors": 0, "force": 0, "request": 0}
        #: (time, angle, force, current, |duty| in force) of the accepted sensor frames of the last window
        self._window: deque[tuple[float, float, float, float, float]] = deque()
        self._over_since: float | None = None
        self._last_request: tuple | None = None
        to = settings.sensor_timeout
        self.rx = {
            "sensors": E2EReceiver("sensors", to),
            "force": E2EReceiver("force", to),
            "request": E2EReceiver("request", settings.request_timeout),
        }
        self.transitions: list[tuple[float, str, str]] = []  # (time, state, fault)
        #: which plausibility rule fired ("angle", "current", "force", "spikes"), for the report
        self.implausible: str | None = None
        self.implausible_samples = 0
        self._spike_run = 0
        self._periods_since = 0  # plant periods since the last plausible angle
        self._last_plausible: tuple[float, float] | None = None  # (time, angle)

    # ------------------------------------------------------------ inputs
    def _accept(self, stream: str, counter: int | None, crc_ok: bool, now: float) -> bool:
        if counter is None:  # E2E off for this stream
            self.rx[stream].last_ok_time = now
            self._consecutive_rejects[stream] = 0
            return True
        ok = self.rx[stream].check(counter, crc_ok, now).accepted
        if ok:
            self._consecutive_rejects[stream] = 0
        else:
            self.rejected += 1
            self._consecutive_rejects[stream] += 1
            if self._consecutive_rejects[stream] > self.s.max_e2e_errors:
                self._enter_fault("E2E_ERRORS", now)
        return ok

    def on_request(self, fields: Mapping[str, float], counter: int | None, crc_ok: bool, now: float,
                   mode: str, controller_label: str, target_type: str) -> None:
        if not self._accept("request", counter, crc_ok, now):
            return
        target = float(fields.get("target", 0.0))
        key = (mode, target, controller_label, target_type)
        if key == self._last_request and self.state != "FAULT":
            return  # the periodic repeat of the request in force
        self._last_request = key
        if self.state == "FAULT":
            if mode == "OFF" and self.fault not in LATCHING_FAULTS and self._inputs_healthy(now):
                self._set_state("IDLE", now, fault="NONE")
            return
        if mode == "OFF":
            self._set_state("IDLE", now)
        elif mode == "APPLY":
            name = CONTROLLER_OF_LABEL.get(controller_label, self.s.controller)
            if controller_label in ("DEFAULT", "NONE"):
                name = self.s.controller
            if not self._target_ok(name, target_type, target):
                self._enter_fault("TARGET_OUT_OF_RANGE", now)
                return
            if (self.state == "APPLY" and self.controller is not None and self._controller_key == name
                    and self.target_type == target_type and getattr(self.controller, "tracking", False)):
                self.target = target  # a tracking controller follows a moving demand without a restart
                return
            self.controller = self._make(name)
            self.controller.reset()
            self._controller_key = name
            self.controller_name = LABEL_OF_CONTROLLER.get(name, "NONE")
            self.target, self.target_type = target, target_type
            self._set_state("APPLY", now)
        elif mode == "HOLD":
            if self.state in ("APPLY", "RELEASE"):
                self._set_state("HOLD", now)
        elif mode == "RELEASE":
            self.controller = self._make("release")
            self.controller.reset()
            self.controller_name = "NONE"
            self.target = self.s.release_target
            self._set_state("RELEASE", now)

    def _target_ok(self, controller: str, target_type: str, target: float) -> bool:
        if target_type not in TARGET_TYPES_OF.get(controller, ANGLE_TARGETS):
            return False
        if target_type == "BRAKE_TORQUE":
            return abs(target) <= self.s.max_torque
        return 0.0 <= target <= self.s.max_target

    def on_force(self, fields: Mapping[str, float], counter: int | None, crc_ok: bool, now: float) -> None:
        if self._accept("force", counter, crc_ok, now):
            self.force = float(fields["force"])

    def on_sensors(self, fields: Mapping[str, float], counter: int | None, crc_ok: bool,
                   now: float) -> Command | None:
        """An accepted sensor frame runs one control period; returns the command to send (None if rejected)."""
        if not self.accept_sensors(fields, counter, crc_ok, now):
            return None
        return self.control(now)

    def accept_sensors(self, fields: Mapping[str, float], counter: int | None, crc_ok: bool, now: float) -> bool:
        """Check a sensor frame and keep it as the newest measurement (a mailbox: newest wins).

        The plant advances its counter by every period it stepped, also those it could not
        send (a late wake-up), so the counter steps add up to the time the next control step spans.
        """
        prev = self.rx["sensors"].last_counter
        if not self._accept("sensors", counter, crc_ok, now):
            return False
        periods = (counter - prev) % 15 if counter is not None and prev is not None else 1
        if self.s.plausibility and not self._plausible_step(float(fields["angle"]), now, periods):
            return False
        self._pending_periods += periods
        self._pending = Measurement(shaft_angle=float(fields["angle"]), motor_current=float(fields["current"]),
                                    clamp_force=self.force)
        self._monitor_current(self._pending.motor_current, now)
        return True

    def control(self, now: float) -> Command | None:
        """One control step on the newest accepted measurement; None if none arrived since the last step."""
        meas = self._pending
        if meas is None:
            return None
        periods = max(1, self._pending_periods)
        self._pending, self._pending_periods = None, 0
        self.last_meas = meas
        self.tick(now)
        if self.s.plausibility:
            self._monitor_plausibility(meas, now)
        if self.state in ("APPLY", "RELEASE") and self.controller is not None:
            out: ControlOutput = self.controller.step(meas, self.target, self.period * periods)
            self.internals = dict(out.internals)
            if out.done:
                self._set_state("HOLD" if self.state == "APPLY" else "IDLE", now)
            if self.state in ("APPLY", "RELEASE"):
                duty = out.duty if math.isfinite(out.duty) else 0.0
                self.command = Command(max(-1.0, min(1.0, duty)), bool(out.enable))
        if self.state == "IDLE":
            self.tracking_error = 0.0
        elif self.target_type == "BRAKE_TORQUE":  # the controller computes the torque from the force
            self.tracking_error = float(self.internals.get("torque_error", 0.0))
        else:
            self.tracking_error = self.target - meas.shaft_angle
        return self.command

    # ------------------------------------------------------------ monitors
    def _monitor_current(self, current: float, now: float) -> None:
        if abs(current) > self.s.overcurrent:
            if self._over_since is None:
                self._over_since = now
            elif now - self._over_since >= self.s.overcurrent_time:
                self._enter_fault("OVERCURRENT", now)
        else:
            self._over_since = None

    def _plausible_step(self, angle: float, now: float, periods: int) -> bool:
        """Rule 4: an angle step no motor can make is a spike: reject the frame; too many in a row: FAULT.

        The time the step may take is the longer of the ECU's clock and the plant's periods since
        the last plausible sample (its alive counter counts periods stepped: a plant catching up
        after a stall moves several periods in one frame, and a backlog reaches the ECU at once).
        """
        self._periods_since += max(1, periods)
        last = self._last_plausible
        if last is not None:
            dt = max(now - last[0], self._periods_since * self.period)
            if abs(angle - last[1]) > self.s.plausibility_speed * dt + self.s.plausibility_angle:
                self.implausible_samples += 1
                self._spike_run += 1
                if self._spike_run > self.s.plausibility_samples:
                    self.implausible = "spikes"
                    self._enter_fault("IMPLAUSIBLE_SENSORS", now)
                return False
        self._spike_run = 0
        self._periods_since = 0
        self._last_plausible = (now, angle)
        return True

    def _monitor_plausibility(self, meas: Measurement, now: float) -> None:
        """Angle vs current vs force over the last window (rules in the module docstring)."""
        s, w = self.s, self._window
        c = self.command
        w.append((now, meas.shaft_angle, meas.clamp_force, meas.motor_current, abs(c.duty) if c.enable else 0.0))
        while w and w[0][0] < now - s.plausibility_window - 1e-9:
            w.popleft()
        if self.state == "FAULT" or len(w) < 2 or now - w[0][0] < s.plausibility_window - 0.5 * self.period:
            return
        angles = [x[1] for x in w]
        frozen = max(angles) - min(angles) < s.plausibility_angle
        driven = self.state in ("APPLY", "RELEASE") and all(x[4] >= s.plausibility_duty for x in w)
        why = None
        if driven and frozen:
            why = "angle"
        elif driven and all(abs(x[3]) < s.plausibility_current for x in w):
            why = "current"
        elif frozen and abs(w[-1][2] - w[0][2]) > s.plausibility_force:
            why = "force"
        if why is not None:
            self.implausible = why
            self._enter_fault("IMPLAUSIBLE_SENSORS", now)

    def _inputs_healthy(self, now: float) -> bool:
        return not any(self._stream_timed_out(k, now) for k in ("sensors", "force"))

    def _stream_timed_out(self, stream: str, now: float) -> bool:
        rx = self.rx[stream]
        return rx.last_ok_time is not None and now - rx.last_ok_time > rx.timeout

    def tick(self, now: float) -> None:
        """Check the stream timeouts (armed once a stream has delivered its first frame)."""
        if self.state == "FAULT":
            return
        if self._stream_timed_out("sensors", now):
            self._enter_fault("SENSOR_TIMEOUT", now)
        elif self._stream_timed_out("force", now):
            self._enter_fault("FORCE_TIMEOUT", now)
        elif self._stream_timed_out("request", now):
            self._enter_fault("REQUEST_TIMEOUT", now)

    # ------------------------------------------------------------ state
    def _enter_fault(self, code: str, now: float) -> None:
        if self.state == "FAULT":
            return
        self._set_state("FAULT", now, fault=code)

    def _set_state(self, state: str, now: float, fault: str | None = None) -> None:
        if fault is not None:
            self.fault = fault
        if state in ("IDLE", "FAULT"):
            self.command = Command(0.0, False)
            if state == "FAULT":
                self.fault_time = now
                self.controller = None
        elif state == "HOLD":
            self.command = Command(0.0, True)  # power cut, bridge shorted: the screw self-locks
        if state != self.state or fault is not None:
            self.state = state
            self.transitions.append((now, state, self.fault))
