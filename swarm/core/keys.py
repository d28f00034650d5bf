"""Every key expression of a run, built and parsed here and nowhere else.

`swarm/<run>/<section>/...`: agent messages on `out/<src>/<dst>/<round>` (agent -> proxy) and
`in/<dst>/<src>/<round>` (proxy -> agent), `metrics/<who>`, `control`, `decision/<src>/<dst>/<round>`,
`roster/<who>` (liveliness), `state/<id>`, `cmd/<id>`, `sim/state`.
"""

from __future__ import annotations

from dataclasses import dataclass

from swarm.core.errors import ConfigError

__all__ = [
    "reserve_key",
    "AGENT_KINDS",
    "PROXY",
    "RECORDER",
    "ROUNDS",
    "ROUND_GL",
    "ROUND_LG",
    "SECTIONS",
    "SIM",
    "SUPERVISOR",
    "Key",
    "cmd_key",
    "control_key",
    "decision_key",
    "in_key",
    "ids_option",
    "ids_text",
    "in_pattern",
    "is_proxy",
    "out_pattern",
    "parse_ids",
    "shard_name",
    "shard_patterns",
    "metrics_key",
    "out_key",
    "parse_key",
    "roster_key",
    "roster_pattern",
    "sealed_key",
    "run_pattern",
    "run_prefix",
    "section_pattern",
    "sim_state_key",
    "state_key",
]

SUPERVISOR = "up"
PROXY = "proxy"
RECORDER = "recorder"
SIM = "sim"
ROUND_LG = "lg"  # local -> global: copies (and FC-Opt's plans) to their owners
ROUND_GL = "gl"  # global -> local: consensus values to the holders
ROUNDS = (ROUND_LG, ROUND_GL)
AGENT_KINDS = {"copy": ROUND_LG, "plan": ROUND_LG, "consensus": ROUND_GL}
SECTIONS = ("out", "in", "metrics", "control", "decision", "roster", "state", "cmd", "sim")


@dataclass(frozen=True)
class Key:
    """One parsed key: its section and the chunks after it (src / dst / round, or who)."""

    run: str
    section: str
    rest: tuple[str, ...] = ()

    def format(self) -> str:
        return "/".join(("swarm", self.run, self.section, *self.rest))

    @property
    def who(self) -> str:
        """The last chunk: the sender or receiver a metrics / roster / state / cmd key names."""
        return self.rest[-1] if self.rest else ""

    @property
    def agent_id(self) -> int | None:
        """`who` as an agent id, None when it is a role name (up, sim, proxy, ...)."""
        return int(self.who) if self.who.isdigit() else None

    @property
    def link(self) -> tuple[int, int, str] | None:
        """(src, dst, round) of an out / in / decision key (as sent: out and decision are
        src/dst, in is dst/src), None for other sections or malformed chunks."""
        if self.section not in ("out", "in", "decision") or len(self.rest) != 3 or not all(c.isdigit() for c in self.rest[:2]):
            return None
        a, b, rnd = int(self.rest[0]), int(self.rest[1]), self.rest[2]
        return (b, a, rnd) if self.section == "in" else (a, b, rnd)


def parse_key(text: str) -> Key | None:
    """The key `text` as a Key, or None when it is not `swarm/<run>/<section>/...`."""
    parts = str(text).split("/")
    if len(parts) < 3 or parts[0] != "swarm":
        return None
    return Key(parts[1], parts[2], tuple(parts[3:]))


def run_prefix(run: str) -> str:
    return f"swarm/{run}"


def run_pattern(run: str) -> str:
    """Every key of the run."""
    return f"swarm/{run}/**"


def section_pattern(run: str, section: str) -> str:
    return f"swarm/{run}/{section}/**"


def out_key(run: str, src: int, dst: int, rnd: str) -> str:
    return f"swarm/{run}/out/{src}/{dst}/{rnd}"


def out_pattern(run: str, src: int) -> str:
    """Every agent message agent `src` sends (a proxy shard takes only its host's senders)."""
    return f"swarm/{run}/out/{src}/**"


def shard_patterns(run: str, ids, rest: bool) -> list[str]:
    """What a recorder of the agents `ids` records: the agent messages they send (`out`) and get
    (`in`), and with `rest` (the head's, beside hosts) every other section of the run; a host's shard
    has only its agents' messages, so the shards' union holds each message once. The sections are
    named one by one: `swarm/<run>/**` would draw the other hosts' agent traffic here."""
    return [f"swarm/{run}/{s}/**" for s in SECTIONS if rest and s not in ("out", "in", "roster")] + [
        p for i in ids for p in (out_pattern(run, i), in_pattern(run, i))]


def parse_ids(text: str) -> list[int]:
    """`0-3,8,10-11` as [0, 1, 2, 3, 8, 10, 11] (sorted, each once); ValueError names the part."""
    out: set[int] = set()
    if not str(text).strip():
        return []  # no agents (a head whose agents are all on hosts)
    for part in str(text).split(","):
        lo, sep, hi = part.strip().partition("-")
        if not lo.isdigit() or (sep and not hi.isdigit()):
            raise ValueError(f"{part!r} is not an id or a range A-B")
        a, b = int(lo), int(hi) if sep else int(lo)
        if b < a or b - a > 4096:
            raise ValueError(f"{part!r} is not a range A-B with A <= B")
        out.update(range(a, b + 1))
    return sorted(out)


def ids_option(option: str, text: str) -> list[int]:
    """The ids of a command-line option (parse_ids), a ConfigError naming the option otherwise."""
    try:
        return parse_ids(text)
    except ValueError as e:
        raise ConfigError(option, text, f"agent ids and ranges, e.g. 4-7,9 ({e})") from None


def shard_name(role: str, host: str) -> str:
    """A host's proxy or recorder shard on the roster: `proxy-h1`, `recorder-h1`."""
    return f"{role}-{host}"


def is_proxy(who: str) -> bool:
    """The run's proxy, or a host's shard of it (`proxy-<host>`)."""
    return who == PROXY or who.startswith(PROXY + "-")


def ids_text(ids) -> str:
    """[0, 1, 2, 3, 8] as `0-3,8` (parse_ids reads it back)."""
    ids, parts = sorted(set(ids)), []
    for i in ids:
        if parts and parts[-1][1] == i - 1:
            parts[-1][1] = i
        else:
            parts.append([i, i])
    return ",".join(f"{a}-{b}" if b > a else f"{a}" for a, b in parts)


def in_key(run: str, dst: int, src: int, rnd: str) -> str:
    return f"swarm/{run}/in/{dst}/{src}/{rnd}"


def metrics_key(run: str, who: int | str) -> str:
    return f"swarm/{run}/metrics/{who}"


def control_key(run: str) -> str:
    return f"swarm/{run}/control"


def decision_key(run: str, src: int, dst: int, rnd: str) -> str:
    return f"swarm/{run}/decision/{src}/{dst}/{rnd}"


def roster_key(run: str, who: int | str) -> str:
    return f"swarm/{run}/roster/{who}"


def state_key(run: str, who: int) -> str:
    return f"swarm/{run}/state/{who}"


def cmd_key(run: str, who: int) -> str:
    return f"swarm/{run}/cmd/{who}"


def sim_state_key(run: str) -> str:
    return f"swarm/{run}/sim/state"


def in_pattern(run: str, dst: int) -> str:
    """Every agent message the proxy forwards to agent `dst`."""
    return f"swarm/{run}/in/{dst}/**"


def roster_pattern(run: str) -> str:
    return f"swarm/{run}/roster/*"


def sealed_key(run: str) -> str:
    """A liveliness token of the supervisor: the run's messages are sealed (swarm/core/seal.py), so
    a joiner without the run's key is refused at once rather than ignored by everyone."""
    return f"swarm/{run}/sealed/{SUPERVISOR}"


def reserve_key(run: str, agent: int | str) -> str:
    """A liveliness token of the supervisor: agent id `agent` is one it spawns, taken before that
    agent is on the roster (a joiner picking the lowest free id must not pick it)."""
    return f"swarm/{run}/reserve/{agent}"
