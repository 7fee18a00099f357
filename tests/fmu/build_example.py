"""`python tests/fmu/build_example.py DIR`: the guide's example FMU plant, built where you can run it.

Writes DIR/IepbC.fmu (the IEPB's physics in C, FMI 3.0 co-simulation, tests/fmu_models.py; needs gcc)
and DIR/iepb_smc_492_fmu.toml (the profile beside it), so that `hil check` and `hil run` of that
profile work as docs/bring-your-own-plant.md shows. Nothing is written into the repository.
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[1]))  # the repository: tests.fmu_builders and tests.fmu_models

from tests.fmu_builders import build_c_fmu3  # noqa: E402
from tests.fmu_models import IEPB_C  # noqa: E402


def main(argv: list[str]) -> int:
    if len(argv) != 1:
        print(__doc__.splitlines()[0], file=sys.stderr)
        return 2
    out = Path(argv[0])
    out.mkdir(parents=True, exist_ok=True)
    fmu = build_c_fmu3(IEPB_C, out)
    shutil.rmtree(out / f"{IEPB_C.identifier}.build", ignore_errors=True)
    profile = shutil.copy(HERE / "iepb_smc_492_fmu.toml", out)
    print(f"{fmu}\n{profile}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
