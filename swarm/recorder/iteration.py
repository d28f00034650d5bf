"""The compact record of one agent-iteration's metrics message that a run's log keeps.

Names along the way: the agent's own numbers are its `IterationStats` (agent/base.py), the
scheduler adds its timings in an `IterationReport` (agent/schedule.py), which the agent process
publishes as a `metrics` message; `MetricsRecord` is what the supervisor and the readers keep of it.

An agent's `metrics` message carries ~16 fields (≈2.3 KB decoded); the supervisor receives one per
agent and iteration and keeps them all for the end-of-run summary, so a long MPC run grew the
supervisor by tens of MiB. `MetricsRecord` keeps only the fields that summary.json, the failure
summary and the progress display read, with the lists as tuples (the staleness values are small
ints, shared by the interpreter). `metrics_record` is the one constructor: the live supervisor
(swarm/deploy) and the recording reader (`swarm.recorder.log.read_log`) both
build their logs with it, so the live summary and `swarm replay --summary` read the same values
in the same order and cannot drift.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["MetricsRecord", "metrics_record", "solve_values", "stale_values"]


@dataclass(frozen=True, slots=True)
class MetricsRecord:
    t: int
    primal: float
    dual: float
    stale_gl: tuple[int, ...]  # staleness of the consensus (z) messages consumed
    stale_lg: tuple[int, ...]  # staleness of the copies consumed
    solve_ms: tuple[float, ...]
    compute_ms: float
    comm_ms: float
    late: bool
    skipped: int
    sent: int  # cumulative, as of this iteration
    received: int
    cpu_ms: float | None = None  # the agent process's CPU over the iteration (None: a recording of an older version)
    capped: int | None = None  # its local solves stopped at their deadline (None: an older recording)


def metrics_record(p: dict) -> MetricsRecord:
    """The record of a decoded `metrics` payload (swarm.core.wire has checked the field types).
    Values are kept as decoded (same Python ints / floats), so every sum and median over them is
    the one computed over the payloads."""
    return MetricsRecord(
        p["t"], p["primal"], p["dual"], tuple(p["stale_gl"]), tuple(p["stale_lg"]), tuple(p["solve_ms"]),
        p["compute_ms"], p["comm_ms"], p["late"], p["skipped"], p["sent"], p["received"], p.get("cpu_ms"), p.get("capped"),
    )


def stale_values(records) -> list[int]:
    """Every staleness value of `records`, consensus (gl) then copies (lg) per record, in order."""
    return [v for r in records for v in r.stale_gl + r.stale_lg]


def solve_values(records) -> list[float]:
    """Every local-solve time (ms) of `records`, in order."""
    return [v for r in records for v in r.solve_ms]
