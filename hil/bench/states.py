"""The ECU's states by their DBC labels: the bench names states, the DBC's value table numbers them.

`ecu_sim` looks its state numbers up the same way, so a DBC that numbers them otherwise
changes nothing in the bench's metrics, events or live line.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from hil.can.codec import FrameCodec


@dataclass(frozen=True)
class EcuStates:
    #: the status frame's state number -> the bench's label ({} where the DBC has no value table)
    labels: Mapping[int, str] = field(default_factory=dict)

    @classmethod
    def of(cls, codec: FrameCodec) -> EcuStates:
        """The status role's `state` numbers by the bench's labels: the role's value map
        (`[roles.status.values.state]`, bench label = the ECU's value) where it has one, else the DBC value
        table's labels ({} if the codec has no status role or no state signal)."""
        rc = codec.get("status")
        if rc is None or "state" not in rc.spec.signals:
            return cls()
        try:
            by_label = rc.values_of("state")
        except KeyError:
            return cls()
        return cls({number: label for label, number in by_label.items()})

    def name(self, number: int) -> str:
        """The label of a state number; the number as text if the DBC has none for it."""
        return self.labels.get(number, str(number))

    def number(self, label: str) -> int | None:
        """The number of a label; None if the DBC does not have it."""
        for n, lab in self.labels.items():
            if lab == label:
                return n
        return None

    def mask(self, states: np.ndarray, label: str) -> np.ndarray:
        """Where the state values equal the label's number (nowhere if the DBC lacks the label)."""
        n = self.number(label)
        return states == n if n is not None else np.zeros(np.shape(states), dtype=bool)


__all__ = ["EcuStates"]
