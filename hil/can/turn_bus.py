"""A CAN bus inside one process for parties that take turns: every frame reaches every other node, in send order.

A lockstep run's order of frames is fixed by its protocol (hil.lockstep), not by a clock, so
its parties need not be processes: stepped in turn by one thread they exchange exactly the
frames they would on a shared bus. `TurnBus` is that bus: a python-can bus per node
(`TurnNode`, a `can.BusABC`) over one FIFO. `send` queues a frame; `pump` hands each queued frame
to every node but its sender, in the order the nodes joined, and a node's reaction (the frames
it sends while it handles one) goes to the back of the queue, as on a CAN bus where a frame
put on the bus after another is received after it. Nothing crosses a thread or a socket, so a
frame costs a function call.

Nodes join with a receiver callback (`on_frame`); a node that joins without one queues what it
receives for `recv`, like python-can's virtual bus. Who receives is fixed for the length of one
`pump` call (nodes join and set their receivers before the frames flow). Another thread may `send` (the bench's UDS
client at the end of a run) while the owner pumps: `deque` appends and pops are atomic.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from typing import Any

import can

Receiver = Callable[[can.Message], Any]


class TurnNode(can.BusABC):
    """One party's connection to a TurnBus (python-can's bus interface: send, recv, shutdown)."""

    def __init__(self, hub: TurnBus, name: str, on_frame: Receiver | None = None, fd: bool = False):
        self._hub, self.name, self.on_frame = hub, name, on_frame
        self._inbox: deque[can.Message] = deque()
        self.channel_info = f"turn bus node {name}"
        super().__init__(channel=name, fd=fd)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._hub.queue.append((self, msg))

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        """Non-blocking: the parties on a TurnBus never wait, the pump drives them."""
        return (self._inbox.popleft() if self._inbox else None), False

    def deliver(self, msg: can.Message) -> None:
        self.receiver()(msg)

    def receiver(self) -> Receiver:
        """What takes this node's frames: its on_frame, else its inbox (a copy of its own)."""
        return self.on_frame if self.on_frame is not None else self._keep

    def _keep(self, msg: can.Message) -> None:
        self._inbox.append(_copy(msg))

    def shutdown(self) -> None:
        self._hub.leave(self)
        super().shutdown()


class TurnBus:
    """The FIFO and the nodes of one in-process bus."""

    def __init__(self) -> None:
        self.queue: deque[tuple[TurnNode, can.Message]] = deque()
        self.nodes: list[TurnNode] = []
        self.frames = 0  # frames pumped

    def node(self, name: str, on_frame: Receiver | None = None, fd: bool = False) -> TurnNode:
        n = TurnNode(self, name, on_frame, fd)
        self.nodes.append(n)
        return n

    def leave(self, node: TurnNode) -> None:
        if node in self.nodes:
            self.nodes.remove(node)

    def close(self) -> None:
        """Shut every node down (python-can's shutdown: each bus closed once)."""
        for n in list(self.nodes):
            n.shutdown()

    def pump(self, limit: int | None = None) -> int:
        """Deliver queued frames (and what they set off) until the queue is empty or `limit` frames went."""
        queue, done = self.queue, 0
        others = {id(n): [m.receiver() for m in self.nodes if m is not n] for n in self.nodes}
        everyone = [m.receiver() for m in self.nodes]  # (a sender that has left)
        while queue and (limit is None or done < limit):
            sender, msg = queue.popleft()
            for take in others.get(id(sender), everyone):
                take(msg)
            done += 1
        self.frames += done
        return done


def _copy(msg: can.Message) -> can.Message:
    """A frame of its own for a node that keeps it (a receiver that stamps it must not change another's)."""
    return can.Message(timestamp=msg.timestamp, arbitration_id=msg.arbitration_id, is_extended_id=msg.is_extended_id,
                       is_remote_frame=msg.is_remote_frame, is_error_frame=msg.is_error_frame, dlc=msg.dlc,
                       data=bytes(msg.data), is_fd=msg.is_fd, bitrate_switch=msg.bitrate_switch,
                       error_state_indicator=msg.error_state_indicator, channel=msg.channel)


__all__ = ["TurnBus", "TurnNode"]
