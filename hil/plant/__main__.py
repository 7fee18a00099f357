"""`python -m hil.plant --profile P.toml --bus INTERFACE:CHANNEL`: the plant emulator."""

from __future__ import annotations

import sys

from hil.endpoint_main import run_endpoint
from hil.plant.process import PlantProcess


def main(argv: list[str] | None = None) -> int:
    return run_endpoint("plant", "python -m hil.plant", __doc__, PlantProcess, section="plant",
                        ready_fields=lambda s: {"actuator": s.actuator}, argv=argv)


if __name__ == "__main__":
    sys.exit(main())
