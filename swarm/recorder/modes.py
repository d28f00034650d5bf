"""What a recording keeps (`swarm up --record all|viz|none`) and what it says about what it left out.

* `all` — every message of the run, plus the visualisation channels (the default).
* `viz` — the visualisation channels, plus the raw channels a run's verdict is computed from
  (`control`: the setup and the supervisor's facts, `metrics/*`: the agents' iteration metrics and
  finals, the proxy's counters, the sim's final; `decision/*` when the proxy logs them) and the
  roster's liveliness. The agent-to-agent traffic (`out`, `in`), `cmd`, `state` and `sim/state`
  are left out: `swarm replay --summary` and `swarm inspect` give the same verdict, but an MPC
  run's figures and animation (drawn from `sim/state` and `cmd`) cannot be redrawn.
* `none` — no recording at all (no recorder process; summary.json from the supervisor's live data).

The recorder still sees every message in every mode that records: it tallies sequence numbers
(`swarm.recorder.seqs`) and counts, per topic, the messages it did not keep (`NOT_KEPT_METADATA`),
so the message counts of summary.json mean the same in `all` and `viz`. It also counts the kinds
of the envelopes it kept (`KINDS_METADATA`), so `swarm inspect` reports them without reading the
messages.
"""

from __future__ import annotations

import json
from collections import Counter

from swarm.core.errors import ConfigError
from swarm.core.keys import parse_key

__all__ = ["KINDS_METADATA", "NOT_KEPT_METADATA", "RECORD_MODES", "VIZ_KEEPS", "Contents", "check_record_mode", "keeps"]

RECORD_MODES = ("all", "viz", "none")
VIZ_KEEPS = ("control", "metrics", "decision", "roster")  # the raw sections a `viz` recording keeps
KINDS_METADATA = "kinds"
NOT_KEPT_METADATA = "not_kept"


def check_record_mode(name: str, mode: str) -> str:
    if mode not in RECORD_MODES:
        raise ConfigError(name, mode, "one of " + ", ".join(RECORD_MODES) + " (all: raw traffic and visualisation; viz: visualisation and what the verdict needs; none: no recording)")
    return mode


def keeps(mode: str, topic: str) -> bool:
    """Whether a recording of `mode` keeps the raw message on `topic`."""
    if mode == "all":
        return True
    if mode == "none":
        return False
    k = parse_key(topic)
    return k is not None and k.section in VIZ_KEEPS


class Contents:
    """The recorder's account of what it kept: envelope kinds written, raw messages left out per topic."""

    def __init__(self) -> None:
        self.kinds: Counter[str] = Counter()
        self.not_kept: Counter[str] = Counter()

    def kept(self, kind: str) -> None:
        self.kinds[kind] += 1

    def left_out(self, topic: str) -> None:
        self.not_kept[topic] += 1

    def metadata(self) -> dict[str, dict[str, str]]:
        """The metadata records (MCAP metadata maps strings to strings) written at finish()."""
        return {
            KINDS_METADATA: {"kinds": json.dumps(dict(sorted(self.kinds.items())))},
            NOT_KEPT_METADATA: {"counts": json.dumps(dict(sorted(self.not_kept.items())))},
        }

    @staticmethod
    def parse(record: dict[str, str], field: str) -> Counter[str] | None:
        """A Counter from one of the metadata records above (None if it does not hold one)."""
        try:
            d = json.loads(record[field])
        except (KeyError, ValueError, TypeError):
            return None
        if not isinstance(d, dict) or not all(isinstance(k, str) and isinstance(v, int) for k, v in d.items()):
            return None
        return Counter(d)
