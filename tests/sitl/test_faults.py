"""sitl.faults: the seeded fault pipe and the plant-fault functions, against independent
re-computations (the same `random.Random` stream replayed by hand; closed forms)."""

from __future__ import annotations

import math
import random

import pytest

from offboard.errors import ConfigError
from sitl.faults import FaultConfig, FaultyPipe, LinkFaults, faults_from_mapping, parse_fault_flags


def test_loss_drops_exactly_the_datagrams_the_seeded_stream_says():
    """Loss 10 %: the lost datagrams are exactly those whose draw from Random(seed) is < 0.10
    (independent replay of the same stream)."""
    pipe = FaultyPipe(LinkFaults(loss_pct=10.0), seed=7)
    for i in range(2000):
        pipe.submit(bytes([i % 256]), 0.0)
    rng = random.Random(7)
    expected_lost = sum(1 for _ in range(2000) if rng.random() * 100.0 < 10.0)
    assert pipe.lost == expected_lost
    assert len(pipe.due(0.0)) == 2000 - expected_lost


def test_jitter_delays_within_bounds_and_reorders():
    """Latency 30 ms + jitter U(0, 20 ms): nothing is due before 30 ms, everything by 50 ms, and
    delivery order differs from send order (jitter larger than the send spacing)."""
    pipe = FaultyPipe(LinkFaults(latency_s=0.03, jitter_s=0.02), seed=1)
    for i in range(200):
        pipe.submit(i.to_bytes(2, "little"), i * 0.001)
    assert pipe.due(0.0299) == []
    out = pipe.due(0.199 + 0.05)
    assert len(out) == 200
    order = [int.from_bytes(d, "little") for d in out]
    assert sorted(order) == list(range(200)) and order != list(range(200))


def test_duplication_delivers_copies():
    """Duplicate 100 %: every datagram arrives twice."""
    pipe = FaultyPipe(LinkFaults(duplicate_pct=100.0), seed=0)
    pipe.submit(b"a", 0.0)
    pipe.submit(b"b", 0.0)
    assert sorted(pipe.due(0.0)) == [b"a", b"a", b"b", b"b"]
    assert pipe.duplicated == 2


def test_reorder_holds_back_by_reorder_hold():
    """Reorder 100 % with hold 30 ms: a datagram sent at 0 is due at 30 ms, not before."""
    pipe = FaultyPipe(LinkFaults(reorder_pct=100.0, reorder_hold_s=0.03), seed=0)
    pipe.submit(b"first", 0.0)
    assert pipe.due(0.029) == [] and pipe.due(0.03) == [b"first"]
    assert pipe.reordered == 1


def test_plant_faults_closed_forms():
    """Freeze window, bias step, thrust scale and the 1-cos gust (peak drag * g at mid-gust)."""
    f = FaultConfig(
        freeze_at_s=5.0,
        freeze_for_s=2.0,
        gyro_bias_at_s=3.0,
        gyro_bias_step_rad_s=(0.1, 0.0, 0.0),
        thrust_loss_at_s=4.0,
        thrust_loss_fraction=0.2,
        gust_at_s=10.0,
        gust_enu_m_s=(6.0, 0.0, 0.0),
        gust_duration_s=2.0,
        gust_drag_n_per_m_s=0.25,
    )
    assert [f.frozen(t) for t in (4.99, 5.0, 6.99, 7.0)] == [False, True, True, False]
    assert f.gyro_bias(2.99) is None and f.gyro_bias(3.0) == (0.1, 0.0, 0.0)
    assert f.thrust_scale(3.99) == 1.0 and f.thrust_scale(4.0) == pytest.approx(0.8)
    assert f.gust_force_enu_n(11.0) == pytest.approx((1.5, 0.0, 0.0))
    assert f.gust_force_enu_n(10.5)[0] == pytest.approx(0.25 * 6.0 * 0.5 * (1 - math.cos(math.pi / 2)))
    assert f.gust_force_enu_n(12.01) is None


def test_flags_both_and_direction_override():
    """--fault both.X applies to each direction; a direction's own key wins."""
    f = parse_fault_flags(
        [
            "both.loss_pct=10",
            "uplink.loss_pct=5",
            "downlink.jitter_s=0.02",
            "thrust_loss_at_s=3",
            "gyro_bias_step_rad_s=0.1,0,0",
        ],
        seed=4,
    )
    assert f.seed == 4
    assert f.uplink == LinkFaults(loss_pct=5.0)
    assert f.downlink == LinkFaults(loss_pct=10.0, jitter_s=0.02)
    assert f.gyro_bias_step_rad_s == (0.1, 0.0, 0.0) and f.thrust_loss_at_s == 3.0


def test_unknown_key_is_rejected_with_the_known_ones():
    """An unknown key names itself and lists the known keys."""
    with pytest.raises(ConfigError) as e:
        faults_from_mapping({"both": {"los_pct": 1}})
    assert e.value.field == "[faults].both.los_pct"
    assert "loss_pct" in e.value.fix


def test_out_of_range_percentage_is_rejected():
    """loss_pct 150 is not a percentage."""
    with pytest.raises(ConfigError) as e:
        parse_fault_flags(["both.loss_pct=150"])
    assert e.value.field == "loss_pct" and "not a percentage" in e.value.problem
