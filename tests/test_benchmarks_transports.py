"""The transports benchmark's pure figures: statistics, loss and order counting, what /proc/net says listens."""

from __future__ import annotations

import math

import numpy as np
import pytest

from benchmarks.transports import (
    combine_rounds,
    igmp_devices,
    jitter,
    listening,
    loopback_only,
    sequence_faults,
    socket_drops,
    stats,
    udp_receive_buffer_errors,
)

_HEAD = "  sl  local_address rem_address   st tx_queue rx_queue tr tm->when retrnsmt   uid  timeout inode\n"
_TCP = (_HEAD
        + "   0: 0100007F:A6EB 00000000:0000 0A 00000000:00000000 00:00000000 00000000     0        0 212566 1 "
          "000000008aaf822d 100 0 0 10 0\n"
        # the same port, an established connection from 127.0.0.1 (not listening)
        + "   1: 0100007F:A6EB 0100007F:D000 01 00000000:00000000 00:00000000 00000000     0        0 212567 1 "
          "000000008aaf822d 100 0 0 10 0\n"
        + "   2: 00000000:07E8 00000000:0000 0A 00000000:00000000 00:00000000 00000000     0        0 1277 1 "
          "000000007d019c9c 100 0 0 10 0\n")
_TCP6 = (_HEAD + "   0: 00000000000000000000000001000000:A6EB 00000000000000000000000000000000:0000 0A "
                 "00000000:00000000 00:00000000 00000000     0        0 212565 1 000000004be765a6 100 0 0 10 0\n")
_UDP = (_HEAD
        + "  12: 00000000:A8DF 00000000:0000 07 00000000:00000000 00:00000000 00000000  1000        0 654321 2 "
          "0000000000000000 17\n"
        + "  13: 0100007F:A8E0 00000000:0000 07 00000000:00000000 00:00000000 00000000  1000        0 654322 2 "
          "0000000000000000 0\n")


@pytest.fixture
def proc_net(tmp_path):
    for name, text in (("tcp", _TCP), ("tcp6", _TCP6), ("udp", _UDP)):
        (tmp_path / name).write_text(text)
    return str(tmp_path)


def test_stats_are_numpys_percentiles_and_the_max():
    values = [5.0, 1.0, 3.0, 2.0, 4.0, 10.0, 0.5]
    s = stats(values)
    assert s["p50"] == pytest.approx(np.percentile(values, 50))
    assert s["p99"] == pytest.approx(np.percentile(values, 99))
    assert s["max"] == 10.0


def test_stats_of_nothing_are_nan():
    assert all(math.isnan(v) for v in stats([]).values())


def test_jitter_is_the_distance_of_each_interval_from_the_period():
    assert jitter([0.0, 0.001, 0.0025, 0.0030], 0.001) == pytest.approx([0.0, 0.0005, 0.0005])
    assert jitter([1.0], 0.001) == []


def test_a_clean_sequence_has_no_fault():
    assert sequence_faults(list(range(10)), 10) == {"lost": 0, "duplicated": 0, "reordered": 0}


def test_lost_duplicated_and_reordered_frames_are_counted_apart():
    # 3 never came, 5 came twice, 2 came after 4 (late), 9 was sent but not seen
    seqs = [0, 1, 4, 2, 5, 5, 6, 7, 8]
    assert sequence_faults(seqs, 10) == {"lost": 2, "duplicated": 1, "reordered": 1}


def test_a_frame_never_sent_is_not_counted_lost():
    assert sequence_faults([0, 1, 2], 2)["lost"] == 0


def test_listening_tcp_is_listening_sockets_of_the_port_in_both_families(proc_net):
    assert listening(0xA6EB, "tcp", proc_net) == ["127.0.0.1", "::1"]
    assert listening(0x07E8, "tcp", proc_net) == ["0.0.0.0"]
    assert listening(0x1234, "tcp", proc_net) == []


def test_listening_udp_takes_every_socket_of_the_port(proc_net):
    assert listening(0xA8DF, "udp", proc_net) == ["0.0.0.0"]
    assert listening(0xA8E0, "udp", proc_net) == ["127.0.0.1"]


def test_loopback_only_needs_addresses_and_all_of_them_loopback():
    assert loopback_only(["127.0.0.1", "::1"])
    assert not loopback_only(["127.0.0.1", "0.0.0.0"])
    assert not loopback_only([])


def test_socket_drops_by_inode(proc_net):
    assert socket_drops(654321, proc_net) == 17
    assert socket_drops(654322, proc_net) == 0
    assert socket_drops(1, proc_net) == -1


def test_udp_receive_buffer_errors_from_snmp(tmp_path):
    snmp = tmp_path / "snmp"
    snmp.write_text("Ip: Forwarding DefaultTTL\nIp: 2 64\n"
                    "Udp: InDatagrams NoPorts InErrors OutDatagrams RcvbufErrors SndbufErrors\n"
                    "Udp: 563274 1 135209 149740 135209 0\n")
    assert udp_receive_buffer_errors(str(snmp)) == 135209
    snmp.write_text("Ip: Forwarding\nIp: 2\n")
    assert udp_receive_buffer_errors(str(snmp)) == -1


def test_igmp_devices_names_the_devices_that_joined_the_group(tmp_path):
    igmp = tmp_path / "igmp"
    igmp.write_text("Idx\tDevice    : Count Querier\tGroup    Users Timer\tReporter\n"
                    "1\tlo        :     1      V3\n\t\t\t\t010000E0     1 0:00000000\t\t0\n"
                    "4\teth0      :     2      V3\n\t\t\t\t02A34AEF     2 0:00000000\t\t0\n"
                    "\t\t\t\t010000E0     1 0:00000000\t\t0\n")
    assert igmp_devices("239.74.163.2", str(igmp)) == ["eth0"]
    assert igmp_devices("224.0.0.1", str(igmp)) == ["eth0", "lo"]
    assert igmp_devices("239.1.1.1", str(igmp)) == []


def _round(lost1, rtt_p99, rtt_max, drops=-1):
    return {"load_r1_lost": lost1, "load_r2_lost": 0, "rtt_p99": rtt_p99, "rtt_max": rtt_max, "sent": 10,
            "load_r1_socket_drops": drops}


def test_rounds_combine_counts_summed_maxima_largest_the_rest_median():
    c = combine_rounds([_round(0, 3.0, 5.0), _round(7, 1.0, 9.0), _round(2, 2.0, 4.0)])
    assert c["load_r1_lost"] == 9 and c["sent"] == 30
    assert c["rtt_max"] == 9.0 and c["rtt_p99"] == 2.0
    assert c["rounds_with_loss"] == 2 and c["rounds"] == 3


def test_a_count_not_measured_in_any_round_stays_not_measured():
    assert combine_rounds([_round(0, 1.0, 1.0), _round(0, 1.0, 1.0)])["load_r1_socket_drops"] == -1
    assert combine_rounds([_round(0, 1.0, 1.0, drops=4), _round(0, 1.0, 1.0, drops=0)])["load_r1_socket_drops"] == 4
