"""`python -m ecu_sim --profile P.toml --bus INTERFACE:CHANNEL`: the virtual brake ECU."""

from __future__ import annotations

import sys

from ecu_sim.ecu import EcuProcess
from hil.endpoint_main import run_endpoint, uds_ids


def main(argv: list[str] | None = None) -> int:
    return run_endpoint("ecu", "python -m ecu_sim", __doc__, EcuProcess, section="ecu", options=uds_ids, argv=argv)


if __name__ == "__main__":
    sys.exit(main())
