"""In-process runtime: N transport-free agents on a virtual iteration clock.

Messages go through the paper's delay model (bridge/delay.py): a message of iteration t
held d iterations is delivered in the same phase of iteration t + d. Deterministic for a
seed: agents run in index order and every delay decision is keyed, not drawn in sequence.
"""

from __future__ import annotations

import time
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from agent.messages import Message
from agent.schedule import PHASE_ORDER, Phase, rounds_used_in
from bridge.delay import Decision, DelayModel

__all__ = ["Engine", "IterationTotals", "PhasedAgent"]


class PhasedAgent(Protocol):
    id: int

    def local_update(self, t: int) -> list: ...
    def receive(self, msg: Message) -> bool: ...
    def global_update(self, t: int) -> list: ...
    def dual_update(self, t: int) -> None: ...
    def end_iteration(self): ...


@dataclass
class IterationTotals:
    """One iteration of every agent at once: what only the in-process engine sees (each agent's
    own numbers are its IterationStats, agent/base.py)."""

    t: int
    primal: float  # sqrt(sum_i primal_i^2), against the z each agent holds
    dual: float
    primal_owner: float  # against the owners' current z
    disagreement: float  # max |p^i_j - p^j_j| between a copy and its owner's own plan
    per_agent_primal: list[float] = field(default_factory=list)
    per_agent_dual: list[float] = field(default_factory=list)
    wall_ms: float = 0.0


_PHASE_OF = {Phase.LOCAL: lambda a, t: a.local_update(t), Phase.GLOBAL: lambda a, t: a.global_update(t), Phase.DUAL: lambda a, t: a.dual_update(t)}


class Engine:
    """Runs agents through the phases of each iteration, routing their messages."""

    def __init__(self, agents: list[PhasedAgent], delay: DelayModel) -> None:
        self.agents = agents
        self.by_id = {a.id: a for a in agents}
        self.delay = delay
        self._queue: dict[tuple[str, int], list[Message]] = defaultdict(list)
        self.sent = 0
        self.delivered = 0
        self.dropped = 0
        self.delayed = 0  # held one iteration or more by the delay model
        self.records: list[IterationTotals] = []
        self.stats: list[list] = []  # per iteration, per agent IterationStats

    def _route(self, msgs: list[Message], t: int) -> None:
        for m in msgs:
            self.sent += 1
            dec: Decision = self.delay.decide(m.round, m.src, m.dst, t)
            if dec.dropped:
                self.dropped += 1
                continue
            self.delayed += int(dec.delay > 0)
            self._queue[(m.round, t + dec.delay)].append(m)

    def _deliver(self, rnd: str, t: int) -> None:
        for m in self._queue.pop((rnd, t), ()):
            dst = self.by_id.get(m.dst)
            if dst is not None:
                dst.receive(m)
                self.delivered += 1

    def step(self, t: int) -> IterationTotals:
        t0 = time.perf_counter()
        for phase in PHASE_ORDER:  # each phase gets the messages of iteration t it uses (agent/schedule.py USED_IN), then runs
            for rnd in rounds_used_in(phase):
                self._deliver(rnd, t)
            out: list[Message] = []
            for a in self.agents:
                out.extend(_PHASE_OF[phase](a, t) or ())
            self._route(out, t)
        wall = 1e3 * (time.perf_counter() - t0)
        st = [a.end_iteration() for a in self.agents]
        self.stats.append(st)
        rec = self._record(t, st, wall)
        self.records.append(rec)
        return rec

    def _record(self, t: int, st: list, wall: float) -> IterationTotals:
        pa = [s.primal for s in st]
        du = [s.dual for s in st]
        po, dis = self._owner_residuals()
        return IterationTotals(t, float(np.linalg.norm(pa)), float(np.linalg.norm(du)), po, dis, pa, du, wall)

    def _owner_residuals(self) -> tuple[float, float]:
        """Primal residual against the owners' current z and the largest copy/owner-plan gap."""
        sq = 0.0
        dis = 0.0
        for a in self.agents:
            if not hasattr(a, "Z"):
                continue
            pos = np.array(a.model.pos_idx)
            for c, j in enumerate(a.nbrs):
                owner = self.by_id.get(j)
                if owner is None:
                    continue
                sq += float(np.sum((a.X[c] - owner.z_own) ** 2) + np.sum((a.U[c] - owner.w_own) ** 2))
                if c:
                    dis = max(dis, float(np.max(np.abs(a.X[c][:, pos] - owner.X[0][:, pos]))))
        return float(np.sqrt(sq)), dis

    def run(self, iterations: int, on_iteration: Callable[[IterationTotals], None] | None = None) -> list[IterationTotals]:
        for t in range(iterations):
            rec = self.step(t)
            if on_iteration is not None:
                on_iteration(rec)
        return self.records
