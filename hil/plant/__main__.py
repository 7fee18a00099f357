"""`python -m hil.plant --profile P.toml --bus INTERFACE:CHANNEL`: the plant emulator."""

from __future__ import annotations

import argparse
import gc
import sys

from hil.errors import HilError


def main(argv: list[str] | None = None) -> int:
    from hil.profile import load_profile
    from hil.can.bus import add_bus_arguments, bus_spec_from_args, default_bus_spec, open_bus
    from hil.can.codec import FrameCodec, load_dbc
    from hil.can.roles import RoleMap
    from hil.plant.process import PlantProcess
    from hil.proc import StopFlag, announce, die_with_parent, raise_priority, report

    parser = argparse.ArgumentParser(prog="python -m hil.plant", description=__doc__)
    parser.add_argument("--profile", required=True, help="bench profile (TOML) with the [plant] and [sensors]")
    add_bus_arguments(parser)
    parser.add_argument("--rt-priority", type=int, default=0, metavar="N",
                        help="SCHED_FIFO priority of the loop where permitted (0, the default: normal scheduling)")
    args = parser.parse_args(argv)
    die_with_parent()
    stop = StopFlag()
    try:
        profile = load_profile(args.profile)
        spec = bus_spec_from_args(args) or default_bus_spec()
        if spec is None:
            parser.error("no bus given and no vcan0 here: pass --bus (e.g. remote:ws://127.0.0.1:54701/)")
        codec = FrameCodec(load_dbc(profile.station.dbc), RoleMap().with_e2e(profile.station.e2e),
                           dbc_path=str(profile.station.dbc))
        with open_bus(spec) as bus:
            proc = PlantProcess(profile, bus, codec)
            announce("plant", bus=str(spec), actuator=profile.plant.actuator)
            sched = raise_priority(args.rt_priority)
            gc.collect()
            gc.freeze()  # start-up objects out of the collector's way: shorter pauses in the loop
            stats = proc.run(stop)
    except HilError as exc:
        print(f"hil.plant: error: {exc}", file=sys.stderr)
        return exc.exit_code
    report("plant", scheduling=sched, **stats)
    return 0


if __name__ == "__main__":
    sys.exit(main())
