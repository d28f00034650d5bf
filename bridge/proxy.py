"""The delay-and-drop proxy: every agent message passes through here (docs/architecture.md §3-4).

Subscribes `swarm/<run>/out/**`, asks the paper's delay model (bridge/delay.py) about
each message with the message's own iteration counter, holds it `d * T` of wall time and
republishes it unchanged on `swarm/<run>/in/<dst>/<src>/<round>` with congestion control
BLOCK. A decision is a pure function of (seed, round, link, iteration): replay recomputes the
realisation from the recorded seed; with `--log-decisions` each one is also published on
`swarm/<run>/decision/<src>/<dst>/<round>`. Invalid messages are dropped and counted by reason.
"""

from __future__ import annotations

import json
import queue
import sys
import threading
import time

import zenoh

from bridge.delay import DelayConfig
from bridge.queue import DelayQueue
from swarm.core.errors import ConfigError, MessageError
from swarm.core.keys import (
    PROXY,
    SUPERVISOR,
    control_key,
    decision_key,
    in_key,
    metrics_key,
    ids_option,
    out_pattern,
    parse_key,
    roster_key,
    section_pattern,
)
from swarm.core.lifecycle import Crashed, ShutdownFlag, guarded, node_main, node_parser, parent_alive
from swarm.core.seal import Replays
from swarm.core.transport import Bus, ZenohBus, client_config
from swarm.core.wire import RejectCounter, Stamper, decode

__all__ = ["Proxy", "run_proxy", "main"]


class Proxy:
    """Decides, holds and forwards. Transport callbacks only enqueue; one thread publishes."""

    def __init__(self, bus: Bus, run: str, delay: DelayConfig, period_s: float, incarnation: int = 0, log_decisions: bool = False,
                 sources: list[int] | None = None, name: str = PROXY) -> None:
        """`sources`: the agents whose messages this proxy takes (a shard on a host of a run across
        machines: its local senders); None: every agent. Every decision is a function of the seed
        and the message's key, so any placement of shards gives the same realisation."""
        if not period_s > 0:
            raise ConfigError("period", period_s, "> 0 seconds")
        self.bus, self.run, self.log_decisions = bus, run, log_decisions
        self.sources, self.name = sources, name
        self.queue = DelayQueue(delay, period_s)
        self.rejected = RejectCounter()
        self.stamper = Stamper(run, name, incarnation)
        self._in: queue.Queue = queue.Queue()
        self.replays = Replays()  # a sealed message repeated by a stranger is forwarded once
        self.stop_seen = threading.Event()
        self.received = 0  # agent messages taken in, valid or not
        self.held_at_stop = 0

    def start(self) -> None:
        for pattern in [section_pattern(self.run, "out")] if self.sources is None else [out_pattern(self.run, i) for i in self.sources]:
            self.bus.subscribe(pattern, guarded(self._on_out, self._in))
        self.bus.subscribe(control_key(self.run), guarded(self._on_control, self._in))
        self.bus.token(roster_key(self.run, self.name))

    def _on_out(self, key: str, data: bytes) -> None:
        self._in.put((time.monotonic(), key, data))

    def on_unsealed(self, key: str, err: MessageError) -> None:
        """A message whose seal failed (the bus's reject): an agent message is counted on the
        proxy's thread, with the others taken in."""
        k = parse_key(key)
        if k is not None and k.section == "out":
            self._in.put((time.monotonic(), None, err))
        else:
            self.rejected.add(err)

    def _on_control(self, key: str, data: bytes) -> None:
        try:
            env = decode(data, run=self.run, key=key)
            self.replays.check(env.src, env.seq)
        except MessageError as e:
            self.rejected.add(e)
            return
        if env.src != SUPERVISOR:
            return
        cmd = env.payload.get("cmd")
        if cmd in ("stop", "finish"):
            self.stop_seen.set()
        elif cmd in ("start", "period") and isinstance(env.payload.get("period_ns"), int) and env.payload["period_ns"] > 0:
            # the run's period: chosen after spawn with --period-ms auto, lengthened while running in lock-step MPC
            self.queue.period_s = env.payload["period_ns"] / 1e9

    def stats(self) -> dict:
        q = self.queue.stats
        return {"received": self.received, "forwarded": q.forwarded, "dropped": q.dropped, "delayed": q.delayed, "rejected": self.rejected.as_dict()}

    def _handle(self, t_recv: float, key: str | None, data) -> None:
        self.received += 1
        try:
            if key is None:  # its seal failed: the bus's verdict
                raise data
            env = decode(data, run=self.run, key=key)
            self.replays.check(env.src, env.seq)
        except MessageError as e:
            self.rejected.add(e)
            return
        src, dst, rnd = parse_key(key).link
        dec = self.queue.push(t_recv, rnd, src, dst, env.it, in_key(self.run, dst, src, rnd), data)
        if self.log_decisions:  # a pure function of (seed, round, link, iteration): replay recomputes it otherwise
            self.bus.put(decision_key(self.run, src, dst, rnd), self.stamper.make("decision", dst, env.it, dec.as_dict()))

    def _release_due(self) -> None:
        for target, data in self.queue.due(time.monotonic()):
            self.bus.put(target, data)

    def step(self, max_wait: float) -> None:
        """Handle what has arrived, release what is due; waits at most `max_wait` seconds."""
        wait = max_wait
        nxt = self.queue.next_due()
        if nxt is not None:
            wait = max(0.0, min(wait, nxt - time.monotonic()))
        try:
            item = self._in.get(timeout=wait)
        except queue.Empty:
            item = None
        while item is not None:
            if isinstance(item, Crashed):  # a callback's bug ends the proxy (swarm up restarts it)
                item.reraise()
            self._handle(*item)
            self._release_due()
            try:
                item = self._in.get_nowait()
            except queue.Empty:
                item = None
        self._release_due()

    def publish_stats(self) -> None:
        self.bus.put(metrics_key(self.run, self.name), self.stamper.make("proxy_stats", SUPERVISOR, -1, self.stats()))


def run_proxy(connect: str, run: str, delay: DelayConfig, period_s: float, parent_pid: int | None = None, stop: ShutdownFlag | None = None,
              incarnation: int = 0, credentials=None, log_decisions: bool = False, seal=None, sources: list[int] | None = None, name: str = PROXY) -> dict:
    stop = stop or ShutdownFlag()
    with zenoh.open(client_config(connect, credentials, run)) as session:
        bus = ZenohBus(session, seal)
        proxy = Proxy(bus, run, delay, period_s, incarnation, log_decisions, sources, name)
        bus.reject = proxy.on_unsealed
        proxy.start()
        last_stats = time.monotonic()
        try:
            while not (stop.is_set() or proxy.stop_seen.is_set()) and parent_alive(parent_pid):
                proxy.step(0.1)
                if time.monotonic() - last_stats >= 1.0:
                    proxy.publish_stats()
                    last_stats = time.monotonic()
        finally:
            proxy.publish_stats()
            proxy.held_at_stop = len(proxy.queue)
            bus.close()
    return {**proxy.stats(), "held_at_stop": proxy.held_at_stop}


def main(argv: list[str] | None = None) -> int:
    ap = node_parser("swarm-proxy", __doc__)
    ap.add_argument("--delay-prob", type=float, default=0.0)
    ap.add_argument("--max-delay", type=int, default=0)
    ap.add_argument("--drop-prob", type=float, default=0.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--period-ms", type=float, required=True)
    ap.add_argument("--incarnation", type=int, default=0, help="restarts before this one (swarm up restarts a dead proxy)")
    ap.add_argument("--log-decisions", action="store_true", help="publish every delay decision on decision/<src>/<dst>/<round>")
    ap.add_argument("--sources", default=None, help="only these agents' messages, e.g. 4-7 (a host's shard); default: every agent's")
    ap.add_argument("--name", default=PROXY, help="roster name (a shard's: proxy-<host>)")

    def body(a) -> int:
        delay = DelayConfig(a.delay_prob, a.max_delay, a.drop_prob, a.seed)
        if a.incarnation < 0:
            raise ConfigError("incarnation", a.incarnation, ">= 0")
        sources = ids_option("--sources", a.sources) if a.sources is not None else None
        stats = run_proxy(a.connect, a.run, delay, a.period_ms / 1e3, a.parent_pid, incarnation=a.incarnation, credentials=a.credentials,
                          log_decisions=a.log_decisions, seal=a.seal, sources=sources, name=a.name)
        print(json.dumps({"proxy": stats}), flush=True)
        return 0

    return node_main(ap, argv, body)


if __name__ == "__main__":
    sys.exit(main())
