"""The one-of-each mechanisms in core: the in-order parallel map, the pacer, the checks."""

from __future__ import annotations

import threading
import time
from concurrent.futures import ThreadPoolExecutor

import pytest

from kerchief.checks import check_duration_s
from kerchief.concurrency import Turns, TurnsEnded, ordered_map
from kerchief.errors import ConfigError
from kerchief.pacing import Pacer


def test_ordered_map_keeps_the_order_whatever_finishes_first():
    def slow_for_small(k: int) -> int:
        time.sleep(0.002 * (10 - k % 10))  # earlier items finish later
        return k * k

    assert list(ordered_map(slow_for_small, range(40), workers=4)) == [k * k for k in range(40)]


def test_ordered_map_holds_at_most_ahead_items_in_flight():
    lock, running, peak = threading.Lock(), [0], [0]
    pulled = []

    def work(k: int) -> int:
        with lock:
            running[0] += 1
            peak[0] = max(peak[0], running[0])
        time.sleep(0.005)
        with lock:
            running[0] -= 1
        return k

    def items():
        for k in range(30):
            pulled.append(k)
            yield k

    out = []
    for k in ordered_map(work, items(), workers=3, ahead=3):
        out.append(k)
        assert len(pulled) - len(out) <= 3  # never more than `ahead` submitted, not yielded
    assert out == list(range(30)) and peak[0] <= 3


def test_ordered_map_raises_the_items_error_and_refuses_bad_sizes():
    def fail_on_5(k: int) -> int:
        if k == 5:
            raise ValueError("five")
        return k

    got = []
    with pytest.raises(ValueError, match="five"):
        for k in ordered_map(fail_on_5, range(10), workers=2):
            got.append(k)
    assert got == [0, 1, 2, 3, 4]
    with pytest.raises(ConfigError, match="workers"):
        list(ordered_map(fail_on_5, [], workers=0))


def test_a_fed_map_reads_ahead_while_the_consumer_is_busy_and_holds_at_most_ahead():
    pulled: list[int] = []

    def items():
        for k in range(20):
            pulled.append(k)
            yield k

    out = []
    for k in ordered_map(lambda k: k * k, items(), workers=2, ahead=4, feeder=True):
        if k == 0:  # the consumer busy elsewhere: the feeder fills the window meanwhile
            deadline = time.monotonic() + 5.0
            while len(pulled) < 5 and time.monotonic() < deadline:
                time.sleep(0.005)
            time.sleep(0.05)
            assert len(pulled) == 5  # the head handed over, `ahead` more read: a slot each
        out.append(k)
        assert len(pulled) - len(out) <= 4
    assert out == [k * k for k in range(20)]


def test_a_fed_map_hands_over_the_results_before_an_items_error_and_stops_its_feeder():
    def items():
        yield from range(6)
        raise ValueError("index cut")

    got = []
    with pytest.raises(ValueError, match="index cut"):
        for k in ordered_map(lambda k: k, items(), workers=2, ahead=3, feeder=True):
            got.append(k)
    assert got == list(range(6))
    fed = ordered_map(lambda k: k, range(1000), workers=2, ahead=3, name="kerchief-t", feeder=True)
    assert next(fed) == 0
    fed.close()  # leaving early: the feeder and the workers are joined
    assert not [t for t in threading.enumerate() if t.name.startswith("kerchief-t")]


def test_turns_run_in_their_order_whichever_worker_comes_first():
    turns, order, inside = Turns(), [], []

    def work(k):
        time.sleep(0.002 * ((7 * k) % 5))  # workers reach their turns out of order
        with turns.turn(k):
            inside.append(k)
            assert len(inside) == 1  # one section at a time
            order.append(k)
            time.sleep(0.0005)
            inside.pop()
        return k

    assert list(ordered_map(work, range(60), workers=4)) == list(range(60))
    assert order == list(range(60))


def test_a_turn_that_raises_ends_the_later_ones():
    turns, ran = Turns(), []

    def work(k):
        with turns.turn(k):
            if k == 3:
                raise RuntimeError("turn 3")
            ran.append(k)
        return k

    with ThreadPoolExecutor(max_workers=3) as pool:
        futures = [pool.submit(work, k) for k in range(8)]
    assert [f.result() for f in futures[:3]] == [0, 1, 2]
    with pytest.raises(RuntimeError, match="turn 3"):
        futures[3].result()
    for f in futures[4:]:
        with pytest.raises(TurnsEnded, match="turn 3 raised RuntimeError"):
            f.result()
    assert ran == [0, 1, 2]
    ended = Turns()
    ended.end("the consumer left")
    with pytest.raises(TurnsEnded, match="the consumer left"), ended.turn(0):
        pass


def test_the_pacer_releases_items_at_their_times_divided_by_speed():
    pacer = Pacer(speed=2.0)
    t0 = time.monotonic()
    released = []
    for t_ns in (0, 100_000_000, 200_000_000):  # 0, 0.1, 0.2 s recorded
        pacer.wait(t_ns)
        released.append(time.monotonic() - t0)
    assert released[2] == pytest.approx(0.1, abs=0.05)  # 0.2 s at twice the speed
    assert released[1] >= 0.05 - 1e-3


def test_the_pacer_stops_waiting_on_stop_and_never_waits_at_speed_0():
    stop = threading.Event()
    pacer = Pacer(1.0, stop)
    pacer.wait(0)
    threading.Timer(0.05, stop.set).start()
    t0 = time.monotonic()
    pacer.wait(60_000_000_000)  # a minute away
    assert time.monotonic() - t0 < 5
    fast = Pacer(0.0)
    t0 = time.monotonic()
    for t_ns in (0, 10**12):
        fast.wait(t_ns)
    assert time.monotonic() - t0 < 1
    for bad in (-1.0, float("nan"), float("inf")):
        with pytest.raises(ConfigError, match="--speed"):
            Pacer(bad)


@pytest.mark.parametrize("value", [0, -1.0, float("nan"), float("inf"), True])
def test_a_duration_must_be_a_positive_finite_number(value):
    with pytest.raises(ConfigError, match="--duration-s must be > 0"):
        check_duration_s(value)
    check_duration_s(0.5)
    check_duration_s(None)
    with pytest.raises(ConfigError, match="at most 10"):
        check_duration_s(11.0, max_s=10.0)
