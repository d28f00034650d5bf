"""What reaches the supervisor, as typed events: decoded in the Zenoh callbacks, handled on its thread."""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

from swarm.core.errors import MessageError
from swarm.core.keys import parse_key
from swarm.core.seal import Replays, RunKey
from swarm.core.transport import opened
from swarm.core.wire import Envelope, decode

__all__ = ["Crashed", "Decision", "Event", "Inlet", "NodeState", "Rejected", "Report", "RosterChange", "SimState"]


class NodeState(StrEnum):
    """A process as the supervisor knows it: its own reports (status messages), then the loss
    policy's view of an agent."""

    JOINED = "joined"
    READY = "ready"
    FINISHED = "finished"
    STOPPED = "stopped"
    ERROR = "error"
    LOST = "lost"  # an agent gone during a run that continues without it
    REJOINING = "rejoining"  # a lost agent back on the roster, served the setup until the sim counts it in
    RUNNING = "running"


@dataclass(frozen=True)
class Rejected:
    """A message that failed validation (or the window check): counted by reason, never used."""

    reason: str


@dataclass(frozen=True)
class Report:
    """A metrics-key message: status, iteration metrics, final plan, proxy stats, the sim's final."""

    src: int | str
    env: Envelope


@dataclass(frozen=True)
class Decision:
    """One delay decision of the proxy (published only when it logs its decisions)."""

    dropped: bool


@dataclass(frozen=True)
class SimState:
    payload: dict


@dataclass(frozen=True)
class RosterChange:
    who: str
    alive: bool


@dataclass(frozen=True)
class Crashed:
    """An exception in one of the supervisor's own threads (a callback, the live view): a bug, which
    ends the tree with its name rather than leaving a thread dead and the run waiting."""

    where: str
    error: BaseException


Event = Rejected | Report | Decision | SimState | RosterChange | Crashed


def _guarded(callback):
    """An Inlet callback whose exception (not a bad message: those are Rejected) becomes Crashed."""

    def run(self, sample) -> None:
        try:
            callback(self, sample)
        except Exception as e:  # noqa: BLE001 - handed to the supervisor's thread
            self.queue.put(Crashed(callback.__name__, e))

    run.__name__ = callback.__name__
    return run


class Inlet:
    """The supervisor's Zenoh callbacks: each opens (swarm/core/seal.py) and decodes one sample into
    an event on `queue` (a message that fails either, or repeats one taken before, becomes
    `Rejected`); all handling happens on the supervisor's thread."""

    def __init__(self, run: str, queue, seal: RunKey | None = None) -> None:
        self.run, self.queue, self.seal = run, queue, seal
        self.replays = Replays()
        self.state_shapes = None  # MPC: Shapes of the sim's state, pinned once the scenario is known

    def _envelope(self, sample, shapes=None) -> Envelope:
        key, data = opened(self.seal, sample)
        env = decode(data, run=self.run, key=key, shapes=shapes)
        self.replays.check(env.src, env.seq)
        return env

    @_guarded
    def on_metrics(self, sample) -> None:
        try:
            env = self._envelope(sample)
        except MessageError as e:
            self.queue.put(Rejected(e.reason))
            return
        self.queue.put(Report(env.src, env))

    @_guarded
    def on_decision(self, sample) -> None:
        try:
            env = self._envelope(sample)
        except MessageError as e:
            self.queue.put(Rejected(e.reason))
            return
        self.queue.put(Decision(bool(env.payload["dropped"])))

    @_guarded
    def on_state(self, sample) -> None:
        try:
            env = self._envelope(sample, self.state_shapes)
            if not isinstance(env.payload.get("step"), int):
                raise MessageError("schema", "sim state without a step")
        except MessageError as e:
            self.queue.put(Rejected(e.reason))
            return
        self.queue.put(SimState(env.payload))

    @_guarded
    def on_roster(self, sample) -> None:
        import zenoh

        k = parse_key(str(sample.key_expr))
        self.queue.put(RosterChange(k.who if k is not None else "", sample.kind == zenoh.SampleKind.PUT))
