"""The link impairment in process (no sockets, the time passed in): loss and duplication at
their probabilities, delay and jitter within their bounds, reordering that reorders, the
same decisions for the same seed, nothing done by the default, bad settings refused; and the
impaired sender's socket only when there is something to impair."""

from __future__ import annotations

import itertools
import math
import socket

import pytest

from qfsitl.mavlink.egress import ImpairedSender
from qfsitl.mavlink.impairment import (
    REORDER_HOLD_S,
    ImpairmentConfig,
    ImpairmentError,
    LinkImpairment,
)
from qfsitl.mavlink.ports import LOOPBACK

N = 10_000
SIGMAS = 5.0  # a binomial count within 5 sigma: fails by chance with probability 6e-7
PERIOD_S = 0.004  # one datagram per control period at 250 Hz
A = (LOOPBACK, 40001)
B = (LOOPBACK, 40002)


def _drive(imp: LinkImpairment, n: int, addrs: tuple = (A,)) -> list[tuple[int, float, float]]:
    """Submit datagrams 0..n-1 one period apart (round robin over ``addrs``) and take each
    out exactly when it is due; (index, submitted s, out s) in the order they came out."""
    out = []
    for i in range(n):
        now = i * PERIOD_S
        while imp.next_due_s() <= now:  # everything due before this send, at its due time
            t = imp.next_due_s()
            out += [(int(d), t) for _, d in imp.due(t)]
        imp.submit(str(i).encode(), addrs[i % len(addrs)], now)
        out += [(int(d), now) for _, d in imp.due(now)]
    while imp.pending():
        t = imp.next_due_s()
        out += [(int(d), t) for _, d in imp.due(t)]
    return [(i, i * PERIOD_S, t) for i, t in out]


def binomial_bound(n: int, p: float) -> float:
    """How far a count of ``n`` draws of probability ``p`` may be from ``p n``: SIGMAS σ."""
    return SIGMAS * math.sqrt(n * p * (1.0 - p))


def test_loss_drops_its_fraction_and_nothing_else() -> None:
    p = 0.2
    imp = LinkImpairment(ImpairmentConfig(loss=p, seed=3))
    out = _drive(imp, N)
    dropped = N - len(out)
    assert abs(dropped - p * N) <= binomial_bound(N, p), dropped
    assert imp.counters["dropped"] == dropped and imp.counters["submitted"] == N
    assert [i for i, _, _ in out] == sorted({i for i, _, _ in out})  # in order, each once
    assert all(sent == t for _, sent, t in out)  # no delay asked: none added


def test_duplication_copies_its_fraction() -> None:
    p = 0.1
    imp = LinkImpairment(ImpairmentConfig(duplicate=p, seed=4))
    out = _drive(imp, N)
    copies = len(out) - N
    assert abs(copies - p * N) <= binomial_bound(N, p), copies
    assert imp.counters["duplicated"] == copies
    assert {i for i, _, _ in out} == set(range(N))  # every one arrives, copies twice at most
    assert max(sum(1 for j, _, _ in out if j == i) for i in range(0, N, 97)) <= 2


def test_delay_and_jitter_stay_within_their_bounds() -> None:
    delay_ms, jitter_ms = 20.0, 5.0
    imp = LinkImpairment(ImpairmentConfig(delay_ms=delay_ms, jitter_ms=jitter_ms,
                                          duplicate=0.2, seed=5))
    out = _drive(imp, 2000)
    lags = [t - sent for _, sent, t in out]
    lo, hi = (delay_ms - jitter_ms) * 1e-3, (delay_ms + jitter_ms) * 1e-3
    eps = 1e-12  # float rounding of now + delay - now
    assert all(lo - eps <= lag <= hi + eps for lag in lags), (min(lags), max(lags))
    # uniform over the band: 2400 lags all within its inner 90 % has probability 0.9**2400
    span = 0.05 * (hi - lo)
    assert min(lags) < lo + span and max(lags) > hi - span
    assert imp.counters["delayed"] == len(out)  # every one was given its delay


def test_jitter_larger_than_the_delay_is_clipped_at_zero() -> None:
    imp = LinkImpairment(ImpairmentConfig(delay_ms=1.0, jitter_ms=3.0, seed=6))
    lags = [t - sent for _, sent, t in _drive(imp, 2000)]
    assert min(lags) == 0.0 and max(lags) <= 4e-3 + 1e-12
    # P(delay <= 0) = (3 - 1) / 6: a third go at once, not counted as delayed
    undelayed = sum(1 for lag in lags if lag == 0.0)
    assert abs(undelayed - 2000 / 3) <= binomial_bound(2000, 1 / 3)
    assert imp.counters["delayed"] == 2000 - undelayed


def test_reordering_puts_a_datagram_right_behind_the_next_one() -> None:
    p = 0.2
    imp = LinkImpairment(ImpairmentConfig(reorder=p, seed=7))
    out = _drive(imp, N, addrs=(A, B))
    order = [i for i, _, _ in out]
    assert sorted(order) == list(range(N))  # none lost, none copied
    # each reordered one comes right after the next datagram to its destination (i + 2 here)
    swapped = [(a, b) for a, b in itertools.pairwise(order) if b < a]
    assert swapped and all(a == b + 2 for a, b in swapped), swapped[:5]
    assert len(swapped) == imp.counters["reordered"]
    # one held per destination at a time (the next one always overtakes): per destination a
    # chain free -(p)-> held -(1)-> free, held a fraction p / (1 + p) of the datagrams; the
    # binomial bound is the looser one (the chain's counts vary less)
    q = p / (1 + p)
    assert abs(len(swapped) - q * N) <= binomial_bound(N, q), len(swapped)
    late = {b for _, b in swapped}
    assert all(t == (i + 2) * PERIOD_S for i, _, t in out if i in late)  # with the next one


def test_a_held_datagram_goes_out_after_the_bounded_hold_if_none_follows() -> None:
    imp = LinkImpairment(ImpairmentConfig(reorder=1.0, delay_ms=2.0))
    imp.submit(b"0", A, 1.0)
    assert imp.due(1.0 + 0.002 + REORDER_HOLD_S - 1e-6) == []
    assert imp.next_due_s() == pytest.approx(1.0 + 0.002 + REORDER_HOLD_S)
    assert imp.due(imp.next_due_s()) == [(A, b"0")]
    assert imp.counters["reorder_expired"] == 1 and imp.counters["reordered"] == 0
    assert imp.next_due_s() == math.inf and imp.pending() == 0


def test_the_same_seed_makes_the_same_decisions_another_seed_others() -> None:
    cfg = ImpairmentConfig(loss=0.2, delay_ms=3.0, jitter_ms=2.0, duplicate=0.1, reorder=0.1,
                           seed=11)
    runs = [_drive(LinkImpairment(cfg, "offboard"), 3000) for _ in range(2)]
    assert runs[0] == runs[1]
    other_seed = _drive(LinkImpairment(ImpairmentConfig(**{**vars(cfg), "seed": 12}),
                                       "offboard"), 3000)
    other_stream = _drive(LinkImpairment(cfg, "vehicle.offboard"), 3000)
    assert other_seed != runs[0] and other_stream != runs[0]
    # the loss pattern is the seed's alone: the other settings do not move it
    lost = {i for i in range(3000)} - {i for i, _, _ in runs[0]}
    loss_only = _drive(LinkImpairment(ImpairmentConfig(loss=0.2, seed=11), "offboard"), 3000)
    assert {i for i in range(3000)} - {i for i, _, _ in loss_only} == lost


def test_the_default_does_nothing_and_sends_through_the_socket_itself() -> None:
    cfg = ImpairmentConfig()
    assert not cfg.active
    out = _drive(LinkImpairment(cfg), 500)
    assert out == [(i, i * PERIOD_S, i * PERIOD_S) for i in range(500)]
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        send, sender = ImpairedSender.for_socket(s, cfg, "x")
        assert sender is None and send == s.sendto  # nothing between the process and the socket
        send, sender = ImpairedSender.for_socket(s, ImpairmentConfig(loss=0.1), "x")
        assert sender is not None and send == sender.sendto
    finally:
        s.close()


@pytest.mark.parametrize(("field", "value"), [
    ("loss", 1.5), ("loss", -0.1), ("loss", math.nan), ("duplicate", 2.0),
    ("reorder", math.nan), ("delay_ms", math.nan), ("delay_ms", -1.0), ("delay_ms", math.inf),
    ("jitter_ms", -0.5), ("jitter_ms", math.inf),
])
def test_a_bad_setting_is_refused_naming_it(field: str, value: float) -> None:
    with pytest.raises(ImpairmentError) as exc:
        ImpairmentConfig(**{field: value})
    assert exc.value.field == field and str(exc.value).startswith(field)
