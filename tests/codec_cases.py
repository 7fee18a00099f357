"""What the compiled codec's tests share: the codecs they check (the bench's DBC and the foreign ECU's, E2E on
and off, every field scaled) and random DBC signal layouts (hypothesis), for decode and encode alike."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from cantools.database.can import Signal
from cantools.database.conversion import BaseConversion
from hypothesis import strategies as st

from hil.can.codec import DEFAULT_DBC, FrameCodec, load_dbc
from hil.can.roles import RoleMap
from hil.profile import load_profile

FOREIGN_PROFILE = Path(__file__).resolve().parent / "foreign_ecu" / "profile.toml"

#: what the compilers leave to the generic path: a multiplexed message, and one whose signals need the generic
#: encoder's care (an offset that makes 0 unencodable)
MUX_DBC = '''VERSION ""
NS_ :
BS_:
BU_: A B
BO_ 100 Mux: 8 A
 SG_ Sel M : 0|8@1+ (1,0) [0|255] "" B
 SG_ Crc m0 : 8|8@1+ (1,0) [0|255] "" B
 SG_ ValA m0 : 16|16@1- (0.1,0) [-100|100] "" B
 SG_ ValB m1 : 16|16@1+ (1,0) [0|1000] "" B
BO_ 200 Offset: 2 A
 SG_ Low : 0|8@1+ (1,10) [10|265] "" B
 SG_ Rest : 8|8@1+ (1,0) [0|255] "" B
'''

LENGTHS = [1, 2, 3, 4, 5, 6, 7, 8, 8, 8, 12, 16, 64]  # bytes: classic CAN mostly, some CAN FD
LIMITS = [(None, None), (0, 100), (-1e3, 1e3), (-5, None), (None, 5)]


def draw_signals(draw, bits: int, taken: set[tuple[int, int]], limits: list = LIMITS) -> list[Signal]:
    """Up to 8 signals in a `bits`-bit payload that overlap neither each other nor `taken` (updated):
    little- and big-endian, signed or not, integers of 1-64 bits and floats, any scale and offset,
    limits from `limits`, choices or not."""
    signals = []
    for i in range(draw(st.integers(1, 8))):
        is_float = draw(st.integers(0, 5)) == 0
        n = draw(st.sampled_from([32, 64])) if is_float else draw(st.integers(1, min(64, bits)))
        if n > bits:
            continue
        first = draw(st.integers(0, bits - n))
        if draw(st.booleans()):
            order, start = "little_endian", first
            where = {(k // 8, k % 8) for k in range(first, first + n)}
        else:  # first: the MSB in network order (bit 0 = byte 0's MSB); start in cantools' sawtooth numbering
            order, start = "big_endian", 8 * (first // 8) + 7 - first % 8
            where = {(k // 8, 7 - k % 8) for k in range(first, first + n)}
        if where & taken:
            continue
        taken |= where
        scale = draw(st.one_of(st.sampled_from([1, 1.0, 2, -1, 0.1, 0.01, 0.001, 1e-6, 0.5, -0.25, 10.0, 3]),
                               st.floats(-1e6, 1e6, allow_nan=False).filter(lambda x: x != 0)))
        offset = draw(st.one_of(st.sampled_from([0, 0.0, -0.0, 1, -40, 0.5, -273.15]),
                                st.floats(-1e6, 1e6, allow_nan=False), st.integers(-10**6, 10**6)))
        choices = draw(st.sampled_from([None, {0: "OFF", 1: "ON"}]))
        lo_hi = draw(st.sampled_from(limits))
        signals.append(Signal(f"S{i}", start, n, order, is_signed=draw(st.booleans()),
                              conversion=BaseConversion.factory(scale, offset, choices, is_float),
                              minimum=lo_hi[0], maximum=lo_hi[1]))
    return signals


def codecs() -> dict[str, FrameCodec]:
    foreign = load_profile(FOREIGN_PROFILE)
    # every field scaled, the counter by 1.0 (a float: int() makes it the counter again)
    scaled = RoleMap({role: dataclasses.replace(spec, scale={f: 1.0 if f == "counter" else 0.5 for f in spec.signals})
                      for role, spec in RoleMap().roles.items()})
    return {
        "bench": FrameCodec(load_dbc(DEFAULT_DBC)),
        "bench_e2e_off": FrameCodec(load_dbc(DEFAULT_DBC), RoleMap().with_e2e(False)),
        "bench_scaled": FrameCodec(load_dbc(DEFAULT_DBC), scaled),
        "foreign": FrameCodec(load_dbc(foreign.station.dbc), foreign.station.role_map()),
        "foreign_e2e_off": FrameCodec(load_dbc(foreign.station.dbc), foreign.station.role_map().with_e2e(False)),
    }
