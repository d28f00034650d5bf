"""Who may speak in a run: every message of a deployed run is sealed with the run's key, and a
receiver takes a message only once.

On an open run (no `--secure`) anyone who reaches the router can publish on the run's keys. The
envelope's fields (counters, sender) are checked for form by `swarm.core.wire.decode`, but a
forged message in good form is indistinguishable from a true one by its content: a sim state at
step -5 once stopped the supervisor's progress watch, a copy from a spoofed sender would change
an agent's plan. So each message carries, in its Zenoh attachment, a 16-byte keyed BLAKE2b tag
over its key expression and its bytes, with a 32-byte key that `swarm up` makes for the run and
hands to its processes (`KEY_ENV`) and to joiners (their join command). A message without a
valid tag is dropped and counted (`unsigned`, `forged`) before anything reads it. The key
expression is in the tag, so a message cannot be moved to another key (an agent's `out` copy
onto the `in` key would skip the proxy's delay); the proxy seals what it forwards anew.

What a stranger can still do is repeat a sealed message as it was. `Replays` drops a message
whose (sender, seq) was taken before: every sender stamps one increasing seq across its keys.
"""

from __future__ import annotations

import hashlib
import hmac
import os
import secrets
import threading

from swarm.core.errors import ConfigError, MessageError

__all__ = ["KEY_ENV", "TAG_BYTES", "Replays", "RunKey", "key_from_env"]

KEY_ENV = "SWARM_RUN_KEY"  # the run's key, hex: set by swarm up for its processes
TAG_BYTES = 16
KEY_BYTES = 32


class RunKey:
    """The run's secret: seals and opens messages."""

    def __init__(self, secret: bytes) -> None:
        if len(secret) != KEY_BYTES:
            raise ConfigError("run key", f"{len(secret)} bytes", f"{KEY_BYTES} bytes ({2 * KEY_BYTES} hex digits)")
        self._secret = bytes(secret)

    @classmethod
    def new(cls) -> RunKey:
        return cls(secrets.token_bytes(KEY_BYTES))

    @classmethod
    def from_hex(cls, text: str, what: str = "--key") -> RunKey:
        try:
            raw = bytes.fromhex(text.strip())
        except ValueError:
            raise ConfigError(what, text, f"{2 * KEY_BYTES} hex digits (the key swarm up printed in the join command)") from None
        if len(raw) != KEY_BYTES:
            raise ConfigError(what, text, f"{2 * KEY_BYTES} hex digits (the key swarm up printed in the join command)")
        return cls(raw)

    @property
    def hex(self) -> str:
        return self._secret.hex()

    def tag(self, key: str, data: bytes) -> bytes:
        h = hashlib.blake2b(key.encode(), key=self._secret, digest_size=TAG_BYTES)
        h.update(b"\0")
        h.update(data)
        return h.digest()

    def check(self, key: str, data: bytes, tag: bytes | None) -> None:
        """Raises MessageError("unsigned" / "forged") unless `tag` seals `data` on `key`."""
        if not tag:
            raise MessageError("unsigned", f"no seal on {key}")
        if len(tag) != TAG_BYTES or not hmac.compare_digest(tag, self.tag(key, data)):
            raise MessageError("forged", f"the seal on {key} does not match")


def key_from_env() -> RunKey | None:
    """The run key a process of `swarm up` was given, None when there is none (a test's own node)."""
    text = os.environ.get(KEY_ENV)
    return RunKey.from_hex(text, KEY_ENV) if text else None


class Replays:
    """The (sender, seq) pairs a receiver has taken: a message seen before is a replay.

    Per sender and incarnation (a restarted or rejoined sender stamps seq = k << 32 | n,
    swarm/core/wire.py Stamper), the highest n and the set of those within `window` below it; an
    n further below is too old to tell apart from a replay and counts as one (a sender's seq grows
    by some tens of messages per iteration, the proxy holds a message a few iterations at most)."""

    def __init__(self, window: int = 1 << 16) -> None:
        self.window = window
        self._seen: dict[object, tuple[int, set[int]]] = {}
        self._lock = threading.Lock()

    def check(self, src: object, seq: int) -> None:
        """Raises MessageError("replayed") for a (src, seq) taken before; records it otherwise."""
        src, seq = (src, seq >> 32), seq & 0xFFFFFFFF
        with self._lock:
            top, seen = self._seen.get(src, (0, set()))
            if seq in seen or seq <= top - self.window:
                raise MessageError("replayed", f"seq {seq} from {src} was taken before")
            seen.add(seq)
            if seq > top:
                top = seq
                if len(seen) > 2 * self.window:
                    seen = {s for s in seen if s > top - self.window}
            self._seen[src] = (top, seen)
