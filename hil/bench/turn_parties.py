"""A lockstep run's virtual ECU and plant as parties in the bench's own process, on a TurnBus.

In lockstep the order of frames is the protocol's (hil.lockstep), so the two programs need not
be processes to exchange exactly their frames: their loops' lockstep calls (`lockstep_begin`,
`lockstep_frame`, `lockstep_done`, `lockstep_report`) are driven here by the frames a
`hil.can.turn_bus.TurnBus` pumps, one thread, no socket. The loops are the very classes the
child programs run (`python -m ecu_sim`, `python -m hil.plant`), built from the same profile
sections, run context and codec; the logs are byte-identical to the processes' (the lockstep
golden test runs both engines). What a separate process adds in lockstep, a start-up of its
own and two socket crossings per tick, is what this engine saves; a bus given on the
command line still gets the parties as processes on that bus.

The bench knows its virtual ECU by name (the program it starts as `python -m ecu_sim`), so its
loop class is looked up by that name here too: hil never imports ecu_sim.
"""

from __future__ import annotations

import importlib
import os
import time
from pathlib import Path
from typing import Any

from hil.bench.endpoints import INTERNAL, Endpoint
from hil.can.bus import BusSpec
from hil.can.codec import FrameCodec
from hil.can.turn_bus import TurnBus, TurnNode
from hil.profile import Profile
from hil.sections import uds_ids

#: role -> (the loop class the role's program runs, by "module:Class"; the profile section it takes)
LOOPS = {"ecu": ("ecu_sim.ecu:EcuProcess", "ecu"), "plant": ("hil.plant.process:PlantProcess", "plant")}
#: the bus spec the log's metadata names for a TurnBus
TURN_BUS_SPEC = BusSpec("virtual", "hil-turn-bus")


def loop_class(role: str) -> type:
    module, _, name = LOOPS[role][0].partition(":")
    return getattr(importlib.import_module(module), name)


class TurnEndpoint(Endpoint):
    """The virtual ECU or plant as a party on the bench's TurnBus (an internal endpoint without a process)."""

    kind = INTERNAL
    adjective = "virtual"

    def __init__(self, role: str, alive_role: str, profile: Profile, hub: TurnBus, codec: FrameCodec):
        self.role, self.alive_role = role, alive_role
        self.module = LOOPS[role][0]
        self._profile, self._hub, self._codec = profile, hub, codec
        self.node: TurnNode | None = None
        self.loop: Any = None
        self._cpu0 = self._wall0 = 0.0

    def launch(self, profile_path: Path, spec: BusSpec) -> None:
        """Build the loop on its node and run it to its first wait for a frame (tick 0)."""
        p = self._profile
        section = getattr(p, LOOPS[self.role][1])
        extra = uds_ids(p.diag) if self.role == "ecu" else {}
        self.node = self._hub.node(self.role, fd=p.station.fd)
        loop = loop_class(self.role)(section, p.run, self.node, self._codec, lockstep=True, **extra)
        self.node.on_frame = loop.lockstep_frame
        self._cpu0, self._wall0 = time.process_time(), time.perf_counter()
        loop.lockstep_begin()
        self.loop = loop  # (only a loop that has begun has a report: a Ctrl-C before it leaves none)

    @property
    def pid(self) -> int | None:
        return os.getpid()

    def dead(self) -> str | None:
        return None

    def stop(self) -> dict:
        if self.loop is None:
            return {}
        loop, self.loop = self.loop, None
        try:
            rep = loop.lockstep_report(cpu=time.process_time() - self._cpu0, wall=time.perf_counter() - self._wall0)
        finally:
            if hasattr(loop, "close"):  # the plant's model (an FMU's instance), as its process's loop does
                loop.close()
        if self.node is not None:
            self.node.shutdown()
        return {**rep, "exit_code": 0, "engine": "turns"}


__all__ = ["LOOPS", "TURN_BUS_SPEC", "TurnEndpoint", "loop_class"]
