"""Bytes the supervisor keeps per agent-iteration: the decoded `metrics` payload vs MetricsRecord.

10 000 synthetic metrics messages (8-agent neighbourhood: 7 links, 8 rho values, 1 solve time),
encoded and decoded with swarm.core.wire as the supervisor receives them; tracemalloc measures what
stays allocated when only the kept object is retained."""

from __future__ import annotations

import random
import tracemalloc

from swarm.core.keys import SUPERVISOR, metrics_key
from swarm.core.wire import Stamper, decode
from swarm.recorder.iteration import metrics_record

RUN, N, K = "mem", 10_000, 7


def messages() -> list[bytes]:
    rnd = random.Random(0)
    st = Stamper(RUN, 3)
    out = []
    for t in range(N):
        p = {
            "t": t, "primal": rnd.random(), "dual": rnd.random(),
            "stale_gl": [rnd.randint(0, 3) for _ in range(K)], "stale_gl_src": [j for j in range(8) if j != 3],
            "stale_lg": [rnd.randint(0, 3) for _ in range(K)], "stale_lg_src": [j for j in range(8) if j != 3],
            "solve_ms": [rnd.uniform(1, 30)], "rho": [rnd.uniform(0.1, 10) for _ in range(K + 1)],
            "compute_ms": rnd.uniform(1, 40), "comm_ms": rnd.uniform(0, 5), "wait_ms": rnd.uniform(0, 50),
            "late": rnd.random() < 0.01, "skipped": 0, "sent": 14 * t + 3, "received": 14 * t + 1,
        }
        out.append(st.make("metrics", SUPERVISOR, t, p))
    return out


def kept_bytes(msgs: list[bytes], keep) -> float:
    key = metrics_key(RUN, 3)
    tracemalloc.start()
    base = tracemalloc.take_snapshot()
    kept = {}
    for m in msgs:
        p = decode(m, run=RUN, key=key).payload
        kept[p["t"]] = keep(p)
    snap = tracemalloc.take_snapshot()
    tracemalloc.stop()
    size = sum(s.size_diff for s in snap.compare_to(base, "filename"))
    del kept
    return size / len(msgs)


if __name__ == "__main__":
    msgs = messages()
    before = kept_bytes(msgs, lambda p: p)
    after = kept_bytes(msgs, metrics_record)
    print(f"per retained agent-iteration (incl. the t -> record dict slot): payload {before:.0f} B, MetricsRecord {after:.0f} B ({before / after:.1f}x smaller)")
