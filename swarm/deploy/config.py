"""What `swarm up` is asked to run, and what it answers: the deployment's configuration, its result
and exit codes."""

from __future__ import annotations

import socket
from dataclasses import dataclass, field
from pathlib import Path

from swarm.core.errors import ConfigError
from swarm.core.keys import ids_text
from swarm.core.lifecycle import EXIT_INTERRUPTED, EXIT_OK, EXIT_PLAN_FAILED, EXIT_TREE_FAILED
from swarm.core.secure import generate, needs_tls
from swarm.core.transport import check_endpoint, check_run_id, router_config
from swarm.deploy.roster import AGENT_LOSS
from swarm.recorder.modes import check_record_mode
from swarm.run.spec import Phases, RunSpec

__all__ = ["DEFAULT_MPC_PERIOD_MS", "DEFAULT_PERIOD_MS", "EXIT_INTERRUPTED", "EXIT_OK", "EXIT_PLAN_FAILED", "EXIT_TREE_FAILED", "UpConfig", "UpResult",
           "host_command", "join_command", "reachable", "router_of"]


from swarm.core.limits import DEFAULT_MPC_PERIOD_MS, DEFAULT_PERIOD_MS  # noqa: E402 - where the CLI reads them, without this module


@dataclass(frozen=True)
class UpConfig:
    spec: RunSpec
    run: str
    out: Path
    agents: int = 8  # agent processes spawned here (ids 0..agents-1)
    wait_for: int | None = None  # agents (local + joined) present before the clock starts; None: `agents`
    listen: str = "tcp/127.0.0.1:7447"
    period_s: float = 1.0  # with period_auto: only until the agents' warm-ups have chosen it
    period_auto: bool = False  # --period-ms auto (swarm/deploy/period.py)
    adapt_period: bool = False  # lock-step MPC: lengthen the period while running when agents fall behind (swarm/deploy/adapt.py)
    phases: Phases = field(default_factory=Phases)
    wait_timeout_s: float = 120.0  # for the roster (joiners) and for readiness
    start_lead_s: float = 0.5  # epoch = start message + this, so every agent has it in time
    progress: bool = True
    gui: bool = False  # the sim opens a PyBullet window
    render: Path | None = None  # a GIF of the run, drawn from the recording when it ends
    on_agent_loss: str = "abort"  # abort: an agent that dies ends the tree; continue (MPC): held in fallback, may rejoin
    secure: bool = False  # user/password auth + per-role ACL (swarm/core/secure.py); credentials in <out>/secure
    tls: bool = False  # TLS on the router endpoint also on loopback (always with --secure beyond loopback)
    log_decisions: bool = False  # the proxy publishes every delay decision (replay recomputes them otherwise)
    record: str = "all"  # what run.mcap keeps: all, viz, none (no recorder: summary from live data); swarm.recorder.modes
    foxglove: tuple[str, int] | None = None  # (host, port): the recorder serves the /viz channels live (Foxglove WebSocket)
    hosts: int = 0  # other machines, each a `swarm host` with its router, proxy shard, recorder shard and host_agents agents
    host_agents: int = 0

    def __post_init__(self) -> None:
        check_record_mode("record", self.record)
        if self.foxglove is not None and self.record == "none":
            raise ConfigError("--foxglove", True, "with --record all or viz (the live view is served by the recorder process, which --record none does not start)")
        if self.foxglove is not None and not (isinstance(self.foxglove[1], int) and 1 <= self.foxglove[1] <= 65535):
            raise ConfigError("--foxglove-port", self.foxglove[1], "a TCP port in 1..65535")
        if self.on_agent_loss not in AGENT_LOSS:
            raise ConfigError("on_agent_loss", self.on_agent_loss, f"one of {', '.join(AGENT_LOSS)}")
        if self.on_agent_loss == "continue" and not self.spec.receding:
            # one plan, fixed neighbourhoods, every agent's final is the result: a hole in it is no result
            raise ConfigError("on_agent_loss", self.on_agent_loss, "abort for trajectory optimisation (continue needs an MPC scenario: circle, warehouse, drones)")
        check_run_id(self.run)
        check_endpoint("listen", self.listen)
        if self.agents < 0:
            raise ConfigError("agents", self.agents, ">= 0 local agent processes")
        if self.n_expected < 2:
            raise ConfigError("wait_for", self.wait_for, ">= 2 agents in the run")
        if self.wait_for is not None and self.wait_for < self.agents:
            raise ConfigError("wait_for", self.wait_for, f">= --agents ({self.agents})")
        if not self.period_s > 0:
            raise ConfigError("period", self.period_s, "> 0")
        if not self.wait_timeout_s > 0:
            raise ConfigError("wait_timeout", self.wait_timeout_s, "> 0")
        if self.hosts:
            if self.host_agents < 1:
                raise ConfigError("--host-agents", self.host_agents, ">= 1 agent on each host (with --hosts)")
            if self.wait_for is not None:
                raise ConfigError("--wait-for", self.wait_for, "unset with --hosts (the run waits for --agents + --hosts x --host-agents)")
            if self.secure:
                raise ConfigError("--secure", True, "not yet with --hosts (the mesh's routers would need their own credentials and TLS)")
        if (self.tls or self.listen.startswith("tls/")) and not self.secure:
            raise ConfigError("--tls" if self.tls else "--listen", True if self.tls else self.listen, "TLS only with --secure (its certificates are generated per run)")

    @property
    def schedule(self):
        return self.spec.schedule

    @property
    def n_expected(self) -> int:
        if self.hosts:
            return self.agents + self.hosts * self.host_agents
        return self.agents if self.wait_for is None else self.wait_for

    def host_ids(self, h: int) -> range:
        """The agent ids of host h (0-based): after the head's, `host_agents` each."""
        return range(self.agents + h * self.host_agents, self.agents + (h + 1) * self.host_agents)

    @property
    def host_names(self) -> list[str]:
        return [f"h{h + 1}" for h in range(self.hosts)]

    @property
    def connect(self) -> str:
        """Where local children connect: the listen endpoint, 0.0.0.0 replaced by loopback."""
        return self.listen.replace("0.0.0.0", "127.0.0.1").replace("[::]", "[::1]")

    @property
    def joiners(self) -> range:
        """The ids left for agents that join from elsewhere (`--wait-for` beyond `--agents`; a
        host's agents are its own)."""
        return range(self.agents, self.agents if self.hosts else self.n_expected)


@dataclass
class UpResult:
    code: int
    reason: str
    summary: dict | None = None
    paths: list[Path] = field(default_factory=list)
    pids_line: str | None = None  # the processes at the end, when the live view did not show them or they changed
    logs: Path | None = None  # <out>/logs/: each process's log, named in a failure line


def _this_host() -> str:
    """This machine's address on its default route (a UDP connect sends nothing), else its name."""
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.connect(("192.0.2.1", 9))  # TEST-NET-1: any routable address picks the interface
            return s.getsockname()[0]
    except OSError:
        return socket.gethostname()


def reachable(listen: str) -> str:
    """The endpoint another machine connects to: a wildcard listen (0.0.0.0, [::]) names this machine."""
    proto, rest = listen.split("/", 1)
    host, port = rest.rsplit(":", 1)
    if host in ("0.0.0.0", "[::]"):
        return f"{proto}/{_this_host()}:{port}"
    return listen


def join_command(cfg: UpConfig, security=None, key=None) -> str:
    """The exact `swarm agent` line that joins this run: with the run's key (swarm/core/seal.py), or
    on a secure run with its credentials file (which holds the key)."""
    listen = security.listen if security is not None else cfg.listen
    line = f"swarm agent --connect {reachable(listen)} --run {cfg.run}"
    if security is None and key is not None:
        line += f" --key {key.hex}"
    if security is not None:
        ids = cfg.joiners
        which = f"agent-{ids[0]}.json" if len(ids) == 1 else f"agent-<id>.json, <id> one of {ids[0]}..{ids[-1]}" if ids else "agent-<id>.json"
        line += f" --credentials {security.folder}/{which}"
    return line


def host_command(cfg: UpConfig, h: int, delay, key=None) -> str:
    """The exact `swarm host` line for host h (0-based): the run's router, key, the host's agent
    ids and the run's delay model (its proxy shard decides for its agents' messages)."""
    line = f"swarm host --connect {reachable(cfg.listen)} --run {cfg.run} --name {cfg.host_names[h]} --ids {ids_text(cfg.host_ids(h))}"
    line += f" --delay-prob {delay.delay_prob!r} --max-delay {delay.max_delay} --drop-prob {delay.drop_prob!r} --seed {delay.seed}"
    return line + (f" --key {key.hex}" if key is not None else "")


def router_of(cfg: UpConfig, say, key=None):
    """The embedded router's config and, with --secure, the run's credentials (generated into
    <out>/secure: user/password per process, the ACL, TLS beyond loopback, the run's key `key`):
    (config, SecureSetup or None)."""
    if not cfg.secure:
        return router_config(cfg.listen), None

    tls = cfg.tls or cfg.listen.startswith("tls/") or needs_tls(cfg.listen)
    sec = generate(cfg.run, cfg.out / "secure", cfg.listen, cfg.connect, range(cfg.n_expected), tls, key.hex if key is not None else None)
    conf = router_config(sec.listen)
    sec.apply_router(conf)
    # with joiners expected the supervisor prints the join line itself, with their credentials files
    join = "" if cfg.joiners else f" (join: {join_command(cfg, sec)})"
    say(f"secure: user/password + ACL{' + TLS' if tls else ''} on {sec.listen}; credentials in {sec.folder}{join}")
    return conf, sec
