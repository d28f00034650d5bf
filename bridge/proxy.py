"""The delay-and-drop proxy: every agent message passes through here (docs/architecture.md §3-4).

Subscribes `swarm/<run>/out/**`, asks the paper's delay model (bridge/delay.py) about
each message with the message's own iteration counter, holds it `d * T` of wall time and
republishes it unchanged on `swarm/<run>/in/<dst>/<src>/<round>` with congestion control
BLOCK. Each decision is published on `swarm/<run>/decision/<src>/<dst>/<round>` so the
recording holds the realisation. Invalid messages are dropped and counted by reason.
"""

from __future__ import annotations

import heapq
import json
import queue
import sys
import threading
import time
from dataclasses import dataclass, field

import zenoh

from bridge.delay import DelayConfig, DelayModel
from swarm.core.keys import PROXY, SUPERVISOR, control_key, decision_key, in_key, metrics_key, roster_key
from swarm.core.wire import RejectCounter, Stamper, decode
from swarm.core.errors import ConfigError, MessageError
from swarm.core.lifecycle import ShutdownFlag, node_main, node_parser, parent_alive
from swarm.core.transport import client_config, undeclare_all

__all__ = ["ProxyStats", "Proxy", "run_proxy", "main"]


@dataclass
class ProxyStats:
    received: int = 0
    forwarded: int = 0
    dropped: int = 0
    delayed: int = 0
    held_at_stop: int = 0
    rejected: RejectCounter = field(default_factory=RejectCounter)

    def as_payload(self) -> dict:
        return {"received": self.received, "forwarded": self.forwarded, "dropped": self.dropped, "delayed": self.delayed, "rejected": self.rejected.as_dict()}


class Proxy:
    """Decides, holds and forwards. Zenoh callbacks only enqueue; one thread publishes."""

    def __init__(self, session: zenoh.Session, run: str, delay: DelayConfig, period_s: float, incarnation: int = 0) -> None:
        if not period_s > 0:
            raise ConfigError("period", period_s, "> 0 seconds")
        self.session, self.run, self.period_s = session, run, period_s
        self.model = DelayModel(delay, record=False)
        self.stats = ProxyStats()
        self.stamper = Stamper(run, PROXY, incarnation)
        self._in: queue.Queue = queue.Queue()
        self._heap: list[tuple[float, int, str, bytes]] = []
        self._pubs: dict[str, zenoh.Publisher] = {}
        self._n = 0
        self.stop_seen = threading.Event()
        self._sub = None
        self._csub = None

    def start(self) -> None:
        self._sub = self.session.declare_subscriber(f"swarm/{self.run}/out/**", self._on_out)
        self._csub = self.session.declare_subscriber(control_key(self.run), self._on_control)

    def _on_out(self, sample: zenoh.Sample) -> None:
        self._in.put((time.monotonic(), str(sample.key_expr), sample.payload.to_bytes()))

    def _on_control(self, sample: zenoh.Sample) -> None:
        try:
            env = decode(sample.payload.to_bytes(), run=self.run, key=str(sample.key_expr))
        except MessageError as e:
            self.stats.rejected.add(e)
            return
        if env.src == SUPERVISOR and env.payload.get("cmd") in ("stop", "finish"):
            self.stop_seen.set()

    def _pub(self, key: str) -> zenoh.Publisher:
        p = self._pubs.get(key)
        if p is None:
            p = self.session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
            self._pubs[key] = p
        return p

    def _handle(self, t_recv: float, key: str, data: bytes) -> None:
        self.stats.received += 1
        try:
            env = decode(data, run=self.run, key=key)
        except MessageError as e:
            self.stats.rejected.add(e)
            return
        rnd = key.rsplit("/", 1)[-1]
        dec = self.model.decide(rnd, env.src, env.dst, env.it)
        self._pub(decision_key(self.run, env.src, env.dst, rnd)).put(self.stamper.make("decision", env.dst, env.it, dec.as_dict()))
        if dec.dropped:
            self.stats.dropped += 1
            return
        target = in_key(self.run, env.dst, env.src, rnd)
        if dec.delay == 0:
            self._pub(target).put(data)
            self.stats.forwarded += 1
            return
        self.stats.delayed += 1
        self._n += 1
        heapq.heappush(self._heap, (t_recv + dec.delay * self.period_s, self._n, target, data))

    def _release_due(self) -> None:
        now = time.monotonic()
        while self._heap and self._heap[0][0] <= now:
            _, _, target, data = heapq.heappop(self._heap)
            self._pub(target).put(data)
            self.stats.forwarded += 1

    def step(self, max_wait: float) -> None:
        """Handle what has arrived, release what is due; waits at most `max_wait` seconds."""
        wait = max_wait
        if self._heap:
            wait = max(0.0, min(wait, self._heap[0][0] - time.monotonic()))
        try:
            item = self._in.get(timeout=wait)
        except queue.Empty:
            item = None
        while item is not None:
            self._handle(*item)
            self._release_due()
            try:
                item = self._in.get_nowait()
            except queue.Empty:
                item = None
        self._release_due()

    def close(self) -> None:
        self.stats.held_at_stop = len(self._heap)
        undeclare_all((self._sub, self._csub), self._pubs.values())
        self._pubs.clear()


def run_proxy(connect: str, run: str, delay: DelayConfig, period_s: float, parent_pid: int | None = None, stop: ShutdownFlag | None = None, incarnation: int = 0, credentials=None) -> ProxyStats:
    stop = stop or ShutdownFlag()
    with zenoh.open(client_config(connect, credentials, run)) as session:
        proxy = Proxy(session, run, delay, period_s, incarnation)
        proxy.start()
        token = session.liveliness().declare_token(roster_key(run, PROXY))
        last_stats = time.monotonic()
        try:
            while not (stop.is_set() or proxy.stop_seen.is_set()) and parent_alive(parent_pid):
                proxy.step(0.1)
                if time.monotonic() - last_stats >= 1.0:
                    session.put(metrics_key(run, PROXY), proxy.stamper.make("proxy_stats", SUPERVISOR, -1, proxy.stats.as_payload()))
                    last_stats = time.monotonic()
        finally:
            session.put(metrics_key(run, PROXY), proxy.stamper.make("proxy_stats", SUPERVISOR, -1, proxy.stats.as_payload()), congestion_control=zenoh.CongestionControl.BLOCK)
            proxy.close()
            token.undeclare()
    return proxy.stats


def main(argv: list[str] | None = None) -> int:
    ap = node_parser("swarm-proxy", __doc__)
    ap.add_argument("--delay-prob", type=float, default=0.0)
    ap.add_argument("--max-delay", type=int, default=0)
    ap.add_argument("--drop-prob", type=float, default=0.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--period-ms", type=float, required=True)
    ap.add_argument("--incarnation", type=int, default=0, help="restarts before this one (swarm up restarts a dead proxy)")

    def body(a) -> int:
        delay = DelayConfig(a.delay_prob, a.max_delay, a.drop_prob, a.seed)
        if a.incarnation < 0:
            raise ConfigError("incarnation", a.incarnation, ">= 0")
        stats = run_proxy(a.connect, a.run, delay, a.period_ms / 1e3, a.parent_pid, incarnation=a.incarnation, credentials=a.credentials)
        print(json.dumps({"proxy": {**stats.as_payload(), "held_at_stop": stats.held_at_stop}}), flush=True)
        return 0

    return node_main(ap, argv, body)


if __name__ == "__main__":
    sys.exit(main())
