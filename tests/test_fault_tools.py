"""The fault injectors themselves: the UDP proxy over real sockets, the radar fault model.

Figures are checked against what the settings imply (binomial bounds, delay windows),
measured on datagrams the test numbers itself.
"""

import math
import socket
import struct
import threading
import time

import numpy as np
import pytest

from sitl.fault_proxy import FaultProxy, LinkFaults, parse_address
from sitl.radar_faults import RadarFaultModel, RadarFaults

pytestmark = pytest.mark.faults


def udp(bind_port=0):
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", bind_port))
    s.settimeout(0.01)
    return s


def drain(sock, until_s):
    got = []
    while time.monotonic() < until_s:
        try:
            data, _ = sock.recvfrom(2048)
        except socket.timeout:
            continue
        got.append((time.monotonic(), data))
    return got


def through_proxy(faults, n=1000, gap_s=0.0005, time_scale=1.0, tail_s=0.5):
    """Send n numbered datagrams vehicle → runtime; returns (send times, received (t, seq) list, proxy)."""
    runtime = udp()
    vehicle = udp()
    proxy_port = udp().getsockname()[1]  # a free port (closed below by the GC: bind again at once)
    proxy = FaultProxy(("127.0.0.1", proxy_port), runtime.getsockname(), faults, time_scale=time_scale).start()
    sent, got = {}, []
    receiver = threading.Thread(target=lambda: got.extend(drain(runtime, time.monotonic() + n * gap_s * 3 + tail_s + 1)))
    receiver.start()   # receive while sending: a socket buffer holds only a few hundred datagrams
    try:
        for i in range(n):
            sent[i] = time.monotonic()
            vehicle.sendto(struct.pack("<I", i) + b"x" * 20, ("127.0.0.1", proxy_port))
            time.sleep(gap_s)
        receiver.join()
    finally:
        proxy.close()
        runtime.close()
        vehicle.close()
    return sent, [(t, struct.unpack("<I", d[:4])[0]) for t, d in got], proxy


def test_parse_and_refuse():
    f = LinkFaults.parse("drop=0.1, delay_ms=100, jitter_ms=50, duplicate=0.02, reorder=0.01, cut=60+5, cut=90+1, seed=4")
    assert (f.drop, f.delay_s, f.jitter_s, f.duplicate, f.reorder, f.seed) == (0.1, 0.1, 0.05, 0.02, 0.01, 4)
    assert f.cuts == [(60.0, 5.0), (90.0, 1.0)]
    for bad, words in (("drop=1.5", "probability"), ("delay_ms=-3", "non-negative"), ("cut=5", r"START\+DURATION"),
                       ("lag=3", "KEY=VALUE"), ("drop", "KEY=VALUE"), ("delay_ms=nan", "non-negative")):
        with pytest.raises(ValueError, match=words):
            LinkFaults.parse(bad)
    assert parse_address("udpin:127.0.0.1:14550") == ("127.0.0.1", 14550)
    with pytest.raises(ValueError):
        parse_address("localhost")


def test_no_faults_passes_everything_in_order():
    sent, got, proxy = through_proxy(LinkFaults(), n=300)
    assert [s for _, s in got] == list(range(300))
    assert proxy.stats["to_runtime"]["delivered"] == 300


def test_drop_rate_within_binomial_bounds():
    n, p = 2000, 0.3
    _, got, proxy = through_proxy(LinkFaults(drop=p, seed=1), n=n, gap_s=0.0002)
    delivered = len({s for _, s in got})
    sd = math.sqrt(n * p * (1 - p))
    assert abs((n - delivered) - n * p) < 4 * sd, (delivered, n)
    assert proxy.stats["to_runtime"]["dropped"] == n - delivered


def test_delay_and_jitter_bound_each_datagram_and_reorder_them():
    delay, jitter = 0.100, 0.050
    sent, got, _ = through_proxy(LinkFaults(delay_s=delay, jitter_s=jitter, seed=2), n=400, gap_s=0.001)
    assert len(got) == 400
    latency = np.array([t - sent[s] for t, s in got])
    assert latency.min() >= delay - jitter - 0.002           # never early
    assert latency.max() <= delay + jitter + 0.030           # late only by scheduling slack
    assert np.std(latency) > jitter / 4                      # the jitter is there (uniform: sd = 29 ms)
    order = [s for _, s in got]
    assert order != sorted(order)                            # jitter ≫ 1 ms gap: packets overtake


def test_time_scale_makes_delays_vehicle_seconds():
    # proxy clock at 5× wall: a 100 ms delay (vehicle time) is 20 ms of wall time
    sent, got, _ = through_proxy(LinkFaults(delay_s=0.100), n=50, gap_s=0.002, time_scale=5.0)
    latency = np.array([t - sent[s] for t, s in got])
    assert 0.018 <= np.median(latency) <= 0.040


def test_duplicates_counted_and_delivered_twice():
    _, got, proxy = through_proxy(LinkFaults(duplicate=0.2, seed=3), n=1000, gap_s=0.0003)
    seqs = [s for _, s in got]
    dups = len(seqs) - len(set(seqs))
    assert dups == proxy.stats["to_runtime"]["duplicated"]
    assert abs(dups - 200) < 4 * math.sqrt(1000 * 0.2 * 0.8)


def test_cut_blocks_both_directions_then_recovers():
    runtime, vehicle = udp(), udp()
    proxy_port = udp().getsockname()[1]
    proxy = FaultProxy(("127.0.0.1", proxy_port), runtime.getsockname(), LinkFaults()).start()
    try:
        vehicle.sendto(b"hello", ("127.0.0.1", proxy_port))
        (_, data), = drain(runtime, time.monotonic() + 0.2)
        assert data == b"hello"
        runtime.sendto(b"reply", ("127.0.0.1", proxy.runtime_side.getsockname()[1]))  # back to the vehicle
        assert [d for _, d in drain(vehicle, time.monotonic() + 0.2)] == [b"reply"]
        proxy.cut(0.5)
        vehicle.sendto(b"lost", ("127.0.0.1", proxy_port))
        runtime.sendto(b"lost too", ("127.0.0.1", proxy.runtime_side.getsockname()[1]))
        assert drain(runtime, time.monotonic() + 0.2) == [] and drain(vehicle, time.monotonic() + 0.05) == []
        time.sleep(0.35)
        vehicle.sendto(b"back", ("127.0.0.1", proxy_port))
        assert [d for _, d in drain(runtime, time.monotonic() + 0.2)] == [b"back"]
        assert proxy.stats["to_runtime"]["cut"] == 1 and proxy.stats["to_vehicle"]["cut"] == 1
    finally:
        proxy.close()
        runtime.close()
        vehicle.close()


def test_scheduled_cut_window_on_the_proxy_clock():
    f = LinkFaults(cuts=[(10.0, 5.0)])
    proxy = FaultProxy(("127.0.0.1", 0), ("127.0.0.1", 9), f, time_scale=1.0)
    try:
        assert not proxy.is_cut(9.99) and proxy.is_cut(10.0) and proxy.is_cut(14.9) and not proxy.is_cut(15.0)
    finally:
        proxy.close()


# ----------------------------------------------------------------------------- radar faults
def encode(ranges, stamp):
    return (stamp, np.array(ranges))


def run_model(faults, n=2000, beams=360):
    model = RadarFaultModel(faults, 10.0)
    out = [model.apply(0.1 * k, np.full(beams, 10.0) - 0.001 * k, encode) for k in range(n)]
    return model, out


def test_radar_dropout_rate():
    model, out = run_model(RadarFaults(dropout=0.2, seed=1))
    lost = sum(o is None for o in out)
    assert abs(lost - 400) < 4 * math.sqrt(2000 * 0.2 * 0.8) and model.counts["dropped"] == lost


def test_radar_freeze_resends_the_same_payload_with_its_old_stamp():
    model, out = run_model(RadarFaults(freeze=(0.02, 1.0), seed=2))
    frozen_runs = 0
    for k in range(1, len(out)):
        if out[k] is out[k - 1]:
            frozen_runs += 1
            assert out[k][0] < 0.1 * k - 1e-9        # an old stamp
    assert frozen_runs == model.counts["frozen"] > 0


def test_radar_nan_bursts_blank_every_beam_for_their_duration():
    model, out = run_model(RadarFaults(nan=(0.01, 1.0), seed=3))
    nan_scans = [o for o in out if o is not None and np.isnan(o[1]).all()]
    assert len(nan_scans) == model.counts["nan"] > 0
    assert model.counts["nan"] <= 10 * model.counts["bursts"] + 1e-9   # 1 s = 10 scans per burst


def test_radar_spurious_returns_only_shorten_5_percent_of_beams():
    model, out = run_model(RadarFaults(spurious=(0.05, 0.5), seed=4))
    touched = 0
    for k, o in enumerate(out):
        true = 10.0 - 0.001 * k
        short = o[1] < true - 1e-12
        assert np.all(o[1] <= true + 1e-12) and np.all(o[1] >= 0.5)
        if short.any():
            touched += 1
            assert short.sum() <= 18
    assert touched == model.counts["spurious"] > 0



def test_sea_clutter_spots_are_runs_of_3_to_6_beams_a_poisson_number_per_scan():
    model = RadarFaultModel(RadarFaults.parse("clutter=1.5,seed=5"), 10.0)
    out = [model.apply(0.1 * k, np.full(360, 10.0), encode) for k in range(2000)]   # nothing in view
    spots = []
    for o in out:
        short = o[1] < 10.0
        # runs of adjacent shortened beams (a spot never wraps here unless it straddles beam 0)
        edges = np.flatnonzero(np.diff(np.concatenate([[0], short.astype(int), [0]])))
        spots += [int(b - a) for a, b in zip(edges[::2], edges[1::2])]
        assert np.all(o[1][short] >= 1.0 - 0.1)
    # overlapping or wrapping spots merge into longer runs, rarely; most are 3–6 beams
    assert sum(3 <= n <= 6 for n in spots) >= 0.95 * len(spots)
    # Poisson(1.5) per scan over 2000 scans: 3000 spots, sd √3000 ≈ 55
    assert abs(model.counts["clutter_spots"] - 3000) < 4 * math.sqrt(3000)
    assert abs(len(spots) - model.counts["clutter_spots"]) < 0.05 * model.counts["clutter_spots"]

def test_radar_beam_count_changes_at_the_given_time():
    model = RadarFaultModel(RadarFaults.parse("beams=60+720"), 10.0)
    assert model.beam_count(59.9, 360) == 360 and model.beam_count(60.0, 360) == 720


def test_radar_fault_spec_errors():
    for bad in ("dropout=2", "freeze=0.1+0", "beams=5", "warp=1", "nan"):
        with pytest.raises(ValueError):
            RadarFaults.parse(bad)
    assert RadarFaults.parse("").any is False
