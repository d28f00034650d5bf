"""The proxy's queue, transport-free: the delay model's decision for every message, held d periods
(in whatever seconds the caller's clock counts), dropped ones never released, order kept."""

from __future__ import annotations

from bridge.delay import DelayConfig, DelayModel
from bridge.queue import DelayQueue


def test_decisions_holds_and_drops_are_the_delay_models():
    cfg = DelayConfig(delay_prob=0.5, max_delay=3, drop_prob=0.2, seed=5)
    q, model, T = DelayQueue(cfg, 0.1), DelayModel(cfg, record=False), 0.1
    links = [(s, d) for s in range(3) for d in range(3) if s != d]
    expect = {}
    for it in range(20):
        for s, d in links:
            dec = q.push(it * T, "lg", s, d, it, f"in/{d}/{s}/{it}", b"%d" % it)
            assert dec == model.decide("lg", s, d, it)
            expect[(s, d, it)] = dec
    released = {}
    for k in range(2 * 20 + 10):
        for target, _ in q.due(k * T / 2 + 1e-9):
            _, d, s, it = target.split("/")
            released[(int(s), int(d), int(it))] = k * T / 2
    assert set(released) == {key for key, e in expect.items() if not e.dropped}
    for (s, d, it), t in released.items():
        due = (it + expect[(s, d, it)].delay) * T
        assert due - 1e-9 <= t < due + T / 2  # released at the first poll at or after its due time
    st = q.stats
    assert st.received == len(expect) and st.dropped == sum(e.dropped for e in expect.values())
    assert st.forwarded == len(released) and len(q) == 0


def test_held_messages_leave_in_due_order():
    q = DelayQueue(DelayConfig(delay_prob=1.0, max_delay=2, seed=1), 1.0)
    for it in range(6):
        q.push(float(it), "gl", 0, 1, it, f"m{it}", b"")
    out = [t for t, _ in q.due(100.0)]
    dues = sorted((it + DelayModel(DelayConfig(delay_prob=1.0, max_delay=2, seed=1), record=False).decide("gl", 0, 1, it).delay, it) for it in range(6))
    assert out == [f"m{it}" for _, it in dues]
