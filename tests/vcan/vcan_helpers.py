"""Helpers of the vcan stage's tests: iproute2 on vcan0, and the figures file the stage prints."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
IP = "/usr/sbin/ip" if os.path.exists("/usr/sbin/ip") else "ip"


def ip_link(*args: str) -> None:
    """`ip link ARGS` with the host's iproute2 (busybox's ip cannot make vcan devices)."""
    subprocess.run([IP, "link", *args], check=True, capture_output=True, text=True, timeout=30)


def vcan0_up() -> None:
    """vcan0 exists and is up, whatever state a test left it in."""
    if not os.path.exists("/sys/class/net/vcan0"):
        ip_link("add", "dev", "vcan0", "type", "vcan")
    ip_link("set", "up", "vcan0")


class Figures:
    """What the tests measured, one JSON line each, for the stage's summary (printed by run-in-qemu.sh)."""

    def __init__(self, path: Path | None):
        self.path = path

    def add(self, name: str, value: object, unit: str = "") -> None:
        print(f"figure: {name} = {value} {unit}".rstrip(), file=sys.stderr)
        if self.path is not None:
            with open(self.path, "a") as f:
                f.write(json.dumps({"name": name, "value": value, "unit": unit}) + "\n")
