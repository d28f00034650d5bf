"""The agents of a run and what happens when one is lost (`--on-agent-loss abort|continue`).

`abort` (default): an agent that dies ends the tree. `continue` (MPC only): an agent lost after
the start is reported and counted, its robot held in fallback by the sim; when it comes back
on the roster under its id it is served the run's setup, then the start, until the sim counts
it in again. Every loss, return and rejoin is an event in the summary.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

from swarm.core.errors import ConfigError
from swarm.deploy.events import NodeState

__all__ = ["AGENT_LOSS", "AgentLoss"]

AGENT_LOSS = ("abort", "continue")


@dataclass
class AgentLoss:
    """Lost agents (by id), the event log, and the rejoiners still being served."""

    policy: str
    t_start: float = field(default_factory=time.monotonic)
    started: bool = False
    expected: set[str] = field(default_factory=set)  # agents in the run, once it has started
    lost: dict[str, dict] = field(default_factory=dict)
    log: list[dict] = field(default_factory=list)
    rejoining: dict[str, dict] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.policy not in AGENT_LOSS:
            raise ConfigError("on_agent_loss", self.policy, f"one of {', '.join(AGENT_LOSS)}")

    def continues(self, who: str) -> bool:
        """An agent of the running run that is lost does not end the tree."""
        return self.policy == "continue" and self.started and who in self.expected and who.isdigit()

    def _wall(self) -> float:
        return round(time.monotonic() - self.t_start, 3)

    def agent_lost(self, who: str, cause: str, step, status: dict, metrics: dict) -> str | None:
        """Record agent `who` as lost (once; a second cause is appended). Returns the line to print."""
        if who in self.lost:  # token gone and exit status: one loss, both causes (or a rejoiner that died)
            if cause not in self.lost[who]["cause"]:
                self.lost[who]["cause"] += f"; {cause}"
            if self.rejoining.pop(who, None) is not None:
                status[who] = NodeState.LOST
                return f"agent {who} failed to rejoin: {cause}"
            return None
        m = metrics.get(int(who), {})
        ev = {
            "agent": int(who), "event": "lost", "step": step, "wall_s": self._wall(), "cause": cause,
            # what this life of the agent sent up to its last reported iteration; its final never comes
            "sent_reported": int(max((p.sent for p in m.values()), default=0)),
            "received_reported": int(max((p.received for p in m.values()), default=0)), "last_iteration": max(m) if m else None,
        }
        self.lost[who] = ev
        self.log.append(ev)
        self.rejoining.pop(who, None)
        status[who] = NodeState.LOST
        return f"agent {who} lost at step {step}: {cause}; the run continues (--on-agent-loss continue), robot {who} held in fallback"

    def agent_back(self, who: str, step, status: dict) -> str:
        self.log.append({"agent": int(who), "event": "token_back", "step": step, "wall_s": self._wall()})
        self.rejoining[who] = {"t_setup": 0.0, "t_start": 0.0}
        status[who] = NodeState.REJOINING
        return f"agent {who} is back on the roster at step {step}: serving it the run's setup"

    def serve(self, step, active: set[int], status: dict, send: Callable[[str, int], None], say: Callable[[str], None]) -> None:
        """Each rejoiner: the setup (once a second, until it is ready), then the start (until the
        sim counts it in); `send(cmd, agent)` puts the control message to that agent only."""
        now = time.monotonic()
        for who, r in list(self.rejoining.items()):
            i = int(who)
            if i in active and status.get(who) in (NodeState.READY, NodeState.RUNNING):
                del self.rejoining[who]
                self.lost.pop(who, None)
                status[who] = NodeState.RUNNING
                self.log.append({"agent": i, "event": "rejoined", "step": step, "wall_s": self._wall()})
                say(f"agent {who} rejoined at step {step}: its commands are applied again")
            elif status.get(who) == NodeState.READY:
                if now - r["t_start"] >= 1.0:
                    send("start", i)
                    r["t_start"] = now
            elif now - r["t_setup"] >= 1.0:
                send("setup", i)
                r["t_setup"] = now

    def facts(self) -> dict:
        return {"policy": self.policy, "events": list(self.log), "not_rejoined": sorted(int(w) for w in self.lost)}
