"""ECU and plant endpoints: internal (a child process the bench starts) or external.

The runner asks for an ECU endpoint and a plant endpoint; which kind satisfies
each is decided when the bench is assembled (`make_endpoint`), never by `if`
chains inside the runner. An external endpoint is whatever already talks on the
bus (a real ECU on an adapter, a real actuator rig): the bench starts nothing
and only waits for its frames.
"""

from __future__ import annotations

import signal
from abc import ABC, abstractmethod
from pathlib import Path

from hil.bench.children import ChildProcess
from hil.can.bus import BusSpec

#: the endpoint kinds, as `hil run --ecu/--plant` names them
INTERNAL, EXTERNAL = "internal", "external"
KINDS = (INTERNAL, EXTERNAL)


class Endpoint(ABC):
    #: "ecu" or "plant"
    role: str
    #: the frame role that proves the endpoint is alive on the bus
    alive_role: str
    #: INTERNAL or EXTERNAL
    kind: str = EXTERNAL
    #: how messages name it: "the virtual plant", "the external ecu"
    adjective: str = "external"

    @abstractmethod
    def launch(self, profile_path: Path, spec: BusSpec) -> None:
        """Start it (if ours) without waiting: the ECU and the plant start side by side."""

    def wait_ready(self, timeout: float) -> None:
        """Until it is on the bus (if ours)."""

    def start(self, profile_path: Path, spec: BusSpec, ready_timeout: float) -> None:
        self.launch(profile_path, spec)
        self.wait_ready(ready_timeout)

    @abstractmethod
    def dead(self) -> str | None:
        """None while alive (or not ours to watch); else what happened."""

    @abstractmethod
    def stop(self) -> dict:
        """Stop it (if ours) and return its closing report."""

    @property
    def pid(self) -> int | None:
        return None

    def __str__(self) -> str:
        return f"{self.adjective} {self.role}"

    # process faults ([[faults]] kind kill / stall): only a process the bench started can take them
    def kill(self) -> float | None:
        """SIGKILL it (an injected fault: its death is not the bench's error); when it was sent."""
        raise NotImplementedError(f"cannot kill an {self}")

    def stall(self) -> float | None:
        """SIGSTOP it; when it was sent."""
        raise NotImplementedError(f"cannot stall an {self}")

    def resume(self) -> float | None:
        """SIGCONT it after a stall; when it was sent."""
        raise NotImplementedError(f"cannot resume an {self}")


class VirtualEndpoint(Endpoint):
    """The bench's own program for the role (the virtual ECU, the plant emulator), as a child process."""

    kind = INTERNAL
    adjective = "virtual"

    def __init__(self, role: str, module: str, alive_role: str, extra_args: list[str] | None = None):
        self.role = role
        self.module = module
        self.alive_role = alive_role
        self.extra_args = list(extra_args or [])
        self.child: ChildProcess | None = None
        #: set by an injected kill: its exit is expected, not the bench's error
        self.killed = False
        self.stalled = False

    @property
    def pid(self) -> int | None:
        return self.child.pid if self.child else None

    def launch(self, profile_path: Path, spec: BusSpec) -> None:
        self.child = ChildProcess(self.role, self.module,
                                  ["--profile", str(profile_path), *self.extra_args, *spec.to_argv()])
        self.child.start()

    def wait_ready(self, timeout: float) -> None:
        assert self.child is not None, "launch() first"
        self.child.wait_ready(timeout)

    def dead(self) -> str | None:
        if self.child is None:
            return None
        rc = self.child.poll()
        if rc is None or self.child.stopping or self.killed:
            return None
        return f"{self.role} process (pid {self.child.pid}) exited with code {rc}: {self.child.stderr_tail(300)}"

    def kill(self) -> float | None:
        assert self.child is not None, "launch() first"
        self.killed = True
        return self.child.send_signal(signal.SIGKILL)

    def stall(self) -> float | None:
        assert self.child is not None, "launch() first"
        t = self.child.send_signal(signal.SIGSTOP)
        self.stalled = t is not None
        return t

    def resume(self) -> float | None:
        assert self.child is not None, "launch() first"
        self.stalled = False
        return self.child.send_signal(signal.SIGCONT)

    def stop(self) -> dict:
        if self.child is None:
            return {}
        if self.stalled:  # a stopped process cannot act on SIGTERM: let it run to end cleanly
            self.resume()
        rc = self.child.stop()
        rep = self.child.report()
        rep["exit_code"] = rc
        self.child.close()
        return rep


class ExternalEndpoint(Endpoint):
    def __init__(self, role: str, alive_role: str):
        self.role = role
        self.alive_role = alive_role

    def launch(self, profile_path: Path, spec: BusSpec) -> None:
        return None

    def dead(self) -> str | None:
        return None

    def stop(self) -> dict:
        return {}


#: role -> (the internal program's module, the frame role that shows it alive)
_ROLES = {"ecu": ("ecu_sim", "status"), "plant": ("hil.plant", "sensors")}
#: role -> the frame role that shows it alive
ALIVE_ROLE = {role: alive for role, (_, alive) in _ROLES.items()}


def make_endpoint(role: str, kind: str, extra_args: list[str] | None = None) -> Endpoint:
    """kind: INTERNAL or EXTERNAL; extra_args: more command-line flags for an internal endpoint's program."""
    if role not in _ROLES:
        raise ValueError(f"unknown endpoint role {role!r}")
    if kind not in KINDS:
        raise ValueError(f"unknown endpoint kind {kind!r} (expected one of {', '.join(KINDS)})")
    module, alive = _ROLES[role]
    return VirtualEndpoint(role, module, alive, extra_args) if kind == INTERNAL else ExternalEndpoint(role, alive)
