"""The compact per-iteration record that the supervisor and the recording readers keep."""

from __future__ import annotations

import dataclasses
import tracemalloc

import pytest

from swarm.core.keys import SUPERVISOR, metrics_key
from swarm.core.wire import Stamper, decode
from swarm.recorder.iteration import MetricsRecord, metrics_record

RUN = "itrec"


def _payload(t: int) -> dict:
    return {
        "t": t, "primal": 0.1 * t + 1e-3, "dual": 0.2, "stale_gl": [0, 1, 2, 0, 0, 1, 3], "stale_gl_src": [0, 1, 2, 4, 5, 6, 7],
        "stale_lg": [1, 0, 0, 2, 0, 0, 0], "stale_lg_src": [0, 1, 2, 4, 5, 6, 7], "solve_ms": [3.25, 4.5], "rho": [1.0] * 8,
        "compute_ms": 7.5, "comm_ms": 0.25, "wait_ms": 40.0, "late": t % 3 == 0, "skipped": t % 2, "sent": 1000 + 14 * t, "received": 990 + 14 * t, "cpu_ms": 6.25,
        "capped": t % 2,
    }


def _decoded(t: int) -> dict:
    return decode(Stamper(RUN, 3).make("metrics", SUPERVISOR, t, _payload(t)), run=RUN, key=metrics_key(RUN, 3)).payload


def test_record_keeps_the_summary_fields_as_decoded():
    p = _decoded(5)
    r = metrics_record(p)
    for f in dataclasses.fields(MetricsRecord):
        v = getattr(r, f.name)
        assert (list(v) if isinstance(v, tuple) else v) == p[f.name], f.name
        assert all(type(a) is type(b) for a, b in zip(v, p[f.name])) if isinstance(v, tuple) else type(v) is type(p[f.name])
    assert r.stale_gl + r.stale_lg == tuple(p["stale_gl"] + p["stale_lg"])  # the order the staleness stats see
    with pytest.raises(dataclasses.FrozenInstanceError):
        r.primal = 0.0  # type: ignore[misc]
    assert not hasattr(r, "__dict__")


def test_record_is_much_smaller_than_the_payload():
    def kept(f) -> int:
        tracemalloc.start()
        base = tracemalloc.take_snapshot()
        keep = {t: f(_decoded(t)) for t in range(2000)}
        size = sum(s.size_diff for s in tracemalloc.take_snapshot().compare_to(base, "filename"))
        tracemalloc.stop()
        assert len(keep) == 2000
        return size

    assert kept(metrics_record) < 0.5 * kept(lambda p: p)
