"""`swarm up` and `swarm agent`: the deployed, multi-process runtime (registered into swarm/cli/__init__.py)."""

from __future__ import annotations

import re
import time
from dataclasses import dataclass, replace
from enum import StrEnum
from pathlib import Path

import typer

from swarm.cli.fields import mpc_outcome, safety_field, status
from swarm.cli.params import (
    SOLVER_HELP,
    PANEL_METHOD,
    PANEL_NETWORK,
    PANEL_OUTPUT,
    PANEL_RECORDING,
    PANEL_RUNTIME,
    PANEL_SCENARIO,
    PANEL_SECURITY,
    AgentLossPolicy,
    Backend,
    DistributedMethod,
    RecordMode,
    Safety,
    Scenario,
    Solver,
    plain,
)
from swarm.core.errors import ConfigError
from swarm.core import registry
from swarm.core.limits import (
    DEFAULT_LISTEN,
    DEFAULT_MPC_PERIOD_MS,
    DEFAULT_PERIOD_MS,
    EXIT_OK,
    EXIT_TREE_FAILED,
    MAX_ADMM_ITERS,
    MAX_AGENTS,
    MAX_HORIZON,
    MAX_ITERATIONS,
    MAX_SIM_S,
    MAX_WAIT_S,
    PERIOD_MS,
    PORT_MAX,
    SEED_MAX,
    SEED_WHY,
    check_int,
    check_number,
    is_int,
)
from swarm.core.seal import RunKey, key_from_env

# The domain, numpy and Zenoh load in the functions that start a run (not at the top): `swarm up
# --help` and an option refused at the edge load none of them (swarm/cli/__init__.py).

__all__ = ["UpArgs", "agent", "register", "up"]

# MPC: every local solve stops at 0.65 T with its current iterate, so that solve-time tails do
# not make agents late (docs/sweeps/up_period.md). trajopt keeps solves to convergence.
DEFAULT_MPC_SOLVE_BY = 0.65
UP_METHOD_HELP = "da (delay-aware), lb (lower-bound), fp (fixed penalty), rb (residual balancing) or fc (fixed-constraint); central has no network, see swarm plan."


def _check(name: str, ok: bool, value, allowed: str) -> None:
    if not ok:
        raise ConfigError(name, value, allowed)


def _check_shared(method: str, agents: int, wait_for: int | None, delay_prob: float, drop_prob: float, seed: int) -> None:
    """The options both `up` paths take alike."""
    _check("--method", method != "central", method, "a distributed method: central has no network (swarm plan --method central)")
    check_int("--agents", agents, 0 if wait_for is not None else 2, MAX_AGENTS, "(each is a process of this machine)" if wait_for is not None else "(from 0 with --wait-for; each is a process of this machine)")
    if wait_for is not None:
        check_int("--wait-for", wait_for, max(2, agents), MAX_AGENTS, f"(>= max(2, --agents={agents}))")
    check_number("--delay-prob", delay_prob, 0.0, 1.0)
    check_number("--drop-prob", drop_prob, 0.0, 1.0)
    check_int("--seed", seed, 0, SEED_MAX, SEED_WHY)


def _check_max_delay(max_delay: int, delay_prob: float, K: int) -> None:
    """--max-delay below the horizon (the paper's d_max < K) and within the iterations a deployed
    receiver still takes (swarm.core.wire.MAX_AGE: a message older is dropped as stale)."""
    from swarm.core.wire import MAX_AGE

    lo, hi = (1 if delay_prob > 0 else 0), min(K - 1, MAX_AGE)
    _check("--max-delay", is_int(max_delay) and lo <= max_delay <= hi, max_delay,
           f"an integer in {lo}..{hi} (below K={K}, the planning horizon in knots, and at most {MAX_AGE}: a receiver drops older messages as stale)")


def _run_id(run: str | None) -> str:
    """--run, or one made from the date and time."""
    from swarm.core.transport import check_run_id

    run = run or time.strftime("run-%Y%m%d-%H%M%S")
    try:
        return check_run_id(run)
    except ConfigError:
        raise ConfigError("--run", run, "1-64 characters from A-Z, a-z, 0-9, _ and - (the run id is part of every message key)") from None


def _preflight(cfg, listen: str | None):
    """The machine's checks before anything starts (swarm/deploy/preflight.py): refused in one line
    with exit 2, or the config to run with its endpoint (the default one moved off a taken port)."""
    from swarm.deploy.preflight import preflight

    pf = preflight(listen, cfg.out, gui=cfg.gui, secure=cfg.secure, default=DEFAULT_LISTEN)
    for note in pf.notes:
        typer.echo(note, err=True)
    return replace(cfg, listen=pf.listen)


def _behind(s: dict) -> list[str]:
    """A note when the runtime fell behind: late iterations, messages that came after the phase
    that was to use them although the proxy did not delay them, and staleness beyond the proxy's
    largest delay (not for FC-Opt, whose staleness is its own: a neighbour that does not count it
    as a neighbour sends it nothing)."""
    tm, st, msg = s.get("timings", {}), s.get("staleness", {}), s.get("messages", {})
    cfg = s.get("config", {})
    late = tm.get("late_iterations") or 0
    lm = tm.get("late_messages")
    late_msgs = max(0, lm - (msg.get("delayed_by_proxy") or 0)) if lm is not None else 0
    beyond = 0 if s.get("method") == "fc" else st.get("beyond_d_max") or 0
    if not late and not beyond:  # behind means late: messages after their phase alone are the transport's (a stopped run has many)
        return []
    d_max = (cfg.get("delay") or cfg.get("mpc", {}).get("delay") or {}).get("max_delay", "d_max")
    parts = [f"{late} agent-iterations missed the {tm.get('period_ms', 0):.0f} ms period"] if late else []
    if late_msgs:
        parts.append(f"{late_msgs} messages the proxy did not delay arrived after the phase that was to use them")
    if beyond:
        parts.append(f"{beyond} consumed messages ({100 * st.get('beyond_d_max_share', 0.0):.2f} %) were staler than the proxy's largest delay ({d_max})")
    return ["behind: " + "; ".join(parts) + ": that staleness is the runtime's, not the network model's. "
            "A longer --period-ms, or fewer agents per core, removes it."]


def _traffic(s: dict) -> str:
    """The staleness and message counts of a summary, as the `up` result line shows them."""
    m = s["messages"]
    # an agent killed mid-run never reports its count: what its lost life sent is said beside it
    lost = f" (+{m['sent_by_lost_lives']} by agent lives lost mid-run, +{m['recorded_not_reported_sent']} unreported)" if m.get("sent_by_lost_lives") is not None else ""
    return (
        f"staleness mean={s['staleness']['mean']:.2f} max={s['staleness']['max']}  "
        f"messages sent={m['sent']}{lost} recorded={m['recorded']} dropped={m['dropped_by_proxy']} rejected={m['rejected']}  "
    )


def _report(res, describe) -> None:
    """The end of both `up` paths: the pids and the files written, then, last, the result line(s)
    `describe(summary)` makes (or why the run failed); exits with the run's code."""

    if res.pids_line:
        typer.echo(res.pids_line)
    for p in res.paths:
        typer.echo(f"wrote {p}")
    s = res.summary
    logs = f"  (each process's log: {res.logs}/)" if res.logs is not None and res.code == EXIT_TREE_FAILED else ""
    if s is None:
        typer.echo(f"FAILED: {res.reason}{logs}", err=True)
    else:
        if res.code != EXIT_OK:
            typer.echo(f"{res.reason}{logs}", err=True)
        for line in _behind(s):
            typer.echo(line, err=True)
        for line in describe(s):
            typer.echo(line)
    raise typer.Exit(res.code)


def _solve_by(value: str | None, default: float | None, latest: float) -> float | None:
    """--solve-by: None gives the scenario's default, `off` no deadline, else a fraction in (0, latest]."""
    if value is None:
        return default
    if value.strip().lower() == "off":
        return None
    allowed = f"a fraction of the period in (0, {latest}], or off"
    try:
        frac = float(value)
    except ValueError:
        raise ConfigError("--solve-by", value, allowed) from None
    _check("--solve-by", 0.0 < frac <= latest, value, allowed)
    return frac


def up(
    scenario: Scenario | None = typer.Option(None, "--scenario", "-s", case_sensitive=False, rich_help_panel=PANEL_SCENARIO, help="circle (default: Dubins cars, MPC), warehouse, drones (MPC), an installed scenario plug-in, or trajopt (circle-swap trajectory optimisation; implied by --iterations / --horizon)."),
    agents: int | None = typer.Option(None, "--agents", "-n", rich_help_panel=PANEL_SCENARIO, help="Agent processes to spawn here (ids 0..n-1); default: the scenario's (8, drones 10)."),
    iterations: int | None = typer.Option(None, "--iterations", rich_help_panel=PANEL_SCENARIO, help="trajopt: ADMM iterations (>= 1, default 30); the run lasts iterations x T."),
    horizon: int | None = typer.Option(None, "--horizon", rich_help_panel=PANEL_SCENARIO, help="trajopt: planning horizon K in knots (>= 2; default: the shared configuration)."),
    time_limit: float | None = typer.Option(None, "--time-limit", rich_help_panel=PANEL_SCENARIO, help="MPC: sim seconds before the run ends (> 0; default: the scenario's)."),
    backend: Backend = typer.Option(Backend.pybullet, "--backend", case_sensitive=False, rich_help_panel=PANEL_SCENARIO, help="MPC sim backend: PyBullet physics, or the robots' own models integrated (no physics, fast)."),
    method: DistributedMethod = typer.Option("da", "--method", "-m", case_sensitive=False, rich_help_panel=PANEL_METHOD, help=UP_METHOD_HELP),
    solver: Solver | None = typer.Option(None, "--solver", case_sensitive=False, rich_help_panel=PANEL_METHOD, help=SOLVER_HELP),
    solve_by: str | None = typer.Option(None, "--solve-by", metavar="FRACTION|off", rich_help_panel=PANEL_METHOD, help=f"Stop every local solve at this fraction of the period, in (0, 0.7], with the solver's current iterate (counted as capped), or `off`: solves run to convergence. Default: {DEFAULT_MPC_SOLVE_BY} for MPC scenarios, off for trajopt."),
    safety: Safety = typer.Option(Safety.on, "--safety", case_sensitive=False, rich_help_panel=PANEL_METHOD, help="MPC: the safety filter between each robot's plan and its motors: on (default) keeps robots r_min apart from their sensed states whatever the plans say; off runs the paper's methods as they are (docs/safety.md)."),
    admm_iters: int = typer.Option(10, "--admm-iters", rich_help_panel=PANEL_METHOD, help="MPC: ADMM iterations per control step (>= 1)."),
    k_neighbours: int = typer.Option(3, "--k-neighbours", rich_help_panel=PANEL_METHOD, help="MPC: neighbours per robot, re-chosen every step (>= 1)."),
    delay_prob: float = typer.Option(0.0, "--delay-prob", rich_help_panel=PANEL_NETWORK, help="Probability in [0, 1] that the proxy delays a message."),
    max_delay: int = typer.Option(2, "--max-delay", rich_help_panel=PANEL_NETWORK, help="Largest delay in iterations (1 <= d_max < K when delaying)."),
    drop_prob: float = typer.Option(0.0, "--drop-prob", rich_help_panel=PANEL_NETWORK, help="Probability in [0, 1] that the proxy drops a message."),
    seed: int = typer.Option(0, "--seed", rich_help_panel=PANEL_NETWORK, help="Seed (>= 0) of the delay realisation and the start jitter."),
    listen: str | None = typer.Option(None, "--listen", metavar="tcp/HOST:PORT", rich_help_panel=PANEL_NETWORK, help=f"Endpoint of the embedded router. Default {DEFAULT_LISTEN} (loopback only), moved to the next free port when taken; tcp/0.0.0.0:PORT lets other machines join (with --secure for authentication)."),
    wait_for: int | None = typer.Option(None, "--wait-for", rich_help_panel=PANEL_NETWORK, help="Start the clock once this many agents (local + joined) are on the roster (>= --agents); the join command is printed."),
    hosts: int = typer.Option(0, "--hosts", rich_help_panel=PANEL_NETWORK, help="Other machines in the run, each a `swarm host` (its own router, proxy and recorder shards, --host-agents agents); their commands are printed. --listen must be reachable from them."),
    host_agents: int = typer.Option(4, "--host-agents", rich_help_panel=PANEL_NETWORK, help="Agents on each host (with --hosts; ids after the head's)."),
    period_ms: str = typer.Option("auto", "--period-ms", metavar="MS|auto", rich_help_panel=PANEL_RUNTIME, help="Iteration period T in ms (trajopt [10, 600000], MPC [1, 60000]), or auto: chosen from a warm-up of every agent on this machine."),
    adapt_period: bool | None = typer.Option(None, "--adapt-period/--fixed-period", rich_help_panel=PANEL_RUNTIME, show_default=False, help="MPC lock-step: lengthen the period (x1.5, announced, recorded) when more than 10 % of the agent-iterations of the last 5 steps missed it. Default: on with --period-ms auto, off with a fixed period; never with --realtime."),
    realtime: bool = typer.Option(False, "--realtime", rich_help_panel=PANEL_RUNTIME, help="MPC: a step every dt = 75 ms of wall time; late commands are late (default: lock-step)."),
    cmd_timeout: float = typer.Option(5.0, "--cmd-timeout", rich_help_panel=PANEL_RUNTIME, help="MPC lock-step: seconds past a step's last iteration to wait for a command before the fallback (> 0)."),
    on_agent_loss: AgentLossPolicy = typer.Option(AgentLossPolicy.abort, "--on-agent-loss", case_sensitive=False, rich_help_panel=PANEL_RUNTIME, help="abort: an agent that dies ends the run; continue (MPC only): the run goes on, its robot held in fallback, and `swarm agent --id K` may rejoin it."),
    wait_timeout: float = typer.Option(120.0, "--wait-timeout", rich_help_panel=PANEL_RUNTIME, help="Seconds to wait for the roster and for readiness (> 0)."),
    run: str | None = typer.Option(None, "--run", rich_help_panel=PANEL_RUNTIME, help="Run id ([A-Za-z0-9_-], default run-<date>-<time>); joiners name it."),
    log_decisions: bool = typer.Option(False, "--log-decisions", rich_help_panel=PANEL_RECORDING, help="The proxy also publishes (and the recording keeps) every delay decision; without it replay recomputes them from the seed."),
    record: RecordMode = typer.Option(RecordMode.all, "--record", case_sensitive=False, rich_help_panel=PANEL_RECORDING, help="What run.mcap keeps: all (every message and the /viz channels), viz (the /viz channels and the control and metrics channels the verdict needs), none (no recorder, no run.mcap; summary.json from live data)."),
    foxglove: bool = typer.Option(False, "--foxglove/--no-foxglove", rich_help_panel=PANEL_RECORDING, help="Serve the run's /viz channels live over the Foxglove WebSocket protocol (Foxglove: Open connection -> ws://localhost:8765)."),
    foxglove_port: int = typer.Option(8765, "--foxglove-port", rich_help_panel=PANEL_RECORDING, help="Port of the live view (1..65535)."),
    foxglove_host: str = typer.Option("127.0.0.1", "--foxglove-host", rich_help_panel=PANEL_RECORDING, help="Address the live view listens on (0.0.0.0: every interface)."),
    secure: bool = typer.Option(False, "--secure", rich_help_panel=PANEL_SECURITY, help="User/password auth and a per-process ACL on the router; credentials written to <out>/secure/ (TLS too beyond loopback)."),
    tls: bool = typer.Option(False, "--tls", rich_help_panel=PANEL_SECURITY, help="With --secure: TLS on the router endpoint also on loopback."),
    out: Path | None = typer.Option(None, "--out", "-o", rich_help_panel=PANEL_OUTPUT, help="Output folder (default recordings/<run>); created once the checks before the start pass."),
    render: Path | None = typer.Option(None, "--render", rich_help_panel=PANEL_OUTPUT, help="Write a GIF of the run (robots, goals, planned horizons), drawn from the recording when the run ends, e.g. out.gif."),
    gui: bool = typer.Option(False, "--gui", rich_help_panel=PANEL_OUTPUT, help="MPC: open the PyBullet window (needs a display)."),
    quiet: bool = typer.Option(False, "--quiet", "-q", rich_help_panel=PANEL_OUTPUT, help="No live progress; only the result lines (and the join command, with --wait-for)."),
) -> None:
    """Run a scenario as a real distributed system: router, proxy, recorder, (sim,) one process per agent."""
    from swarm.core.transport import check_endpoint
    from swarm.run.spec import Phases

    a = UpArgs(**{k: plain(v) if isinstance(v, StrEnum) else v for k, v in locals().items() if k in UpArgs.__dataclass_fields__})
    _check("--foxglove-port", is_int(a.foxglove_port) and 1 <= a.foxglove_port <= PORT_MAX, a.foxglove_port, f"a TCP port in 1..{PORT_MAX}")
    if a.scenario is None:
        a = replace(a, scenario="trajopt" if (a.iterations is not None or a.horizon is not None) else "circle")

    registry.check()  # a broken plug-in installed: one line naming it, nothing started
    a = replace(a, live=_recording(a.record, a.foxglove, a.foxglove_host, a.foxglove_port, a.render, a.scenario),
                phases=Phases(solve_by=_solve_by(a.solve_by, DEFAULT_MPC_SOLVE_BY if a.scenario != "trajopt" else None, Phases().global_at)))
    check_int("--hosts", a.hosts, 0, 64)
    if a.hosts:  # what else --hosts cannot go with, UpConfig refuses
        check_int("--host-agents", a.host_agents, 1, MAX_AGENTS)
    _check_shared(a.method, a.agents if a.agents is not None else 2, a.total(a.agents or 0) if a.hosts else a.wait_for, a.delay_prob, a.drop_prob, a.seed)
    check_number("--wait-timeout", a.wait_timeout, 0.0, MAX_WAIT_S, lo_open=True, unit="s")
    _check("--render", a.render is None or a.render.suffix.lower() == ".gif", a.render, "a path ending in .gif")
    if a.listen is not None:

        check_endpoint("--listen", a.listen)
    a = replace(a, run=_run_id(a.run))
    return _up_mpc(a) if a.scenario != "trajopt" else _up_oneshot(a)


@dataclass(frozen=True)
class UpArgs:
    """`swarm up`'s options as given (plain values), then filled in: what the two paths read."""

    scenario: str | None
    agents: int | None
    iterations: int | None
    horizon: int | None
    time_limit: float | None
    backend: str
    method: str
    solver: str | None
    solve_by: str | None
    safety: str
    admm_iters: int
    k_neighbours: int
    delay_prob: float
    max_delay: int
    drop_prob: float
    seed: int
    listen: str | None
    wait_for: int | None
    hosts: int
    host_agents: int
    period_ms: str
    adapt_period: bool | None
    realtime: bool
    cmd_timeout: float
    on_agent_loss: str
    wait_timeout: float
    run: str | None
    log_decisions: bool
    record: str
    foxglove: bool
    foxglove_port: int
    foxglove_host: str
    secure: bool
    tls: bool
    out: Path | None
    render: Path | None
    gui: bool
    quiet: bool
    live: tuple[str, int] | None = None  # the Foxglove live view's (host, port), when asked for
    phases: object = None  # swarm.run.spec.Phases, with --solve-by

    def config(self, spec, agents: int, period_ms: float, period_auto: bool, **more):
        """The deployment's config (swarm.deploy.UpConfig) of this run and its spec."""
        from swarm.deploy import UpConfig

        return UpConfig(spec=spec, run=self.run, out=self.out or Path("recordings") / self.run, agents=agents, wait_for=self.wait_for, listen=self.listen or DEFAULT_LISTEN,
                        period_s=period_ms / 1e3, period_auto=period_auto, wait_timeout_s=self.wait_timeout, progress=not self.quiet, secure=self.secure, tls=self.tls,
                        phases=self.phases, log_decisions=self.log_decisions, render=self.render, record=self.record, foxglove=self.live,
                        hosts=self.hosts, host_agents=self.host_agents if self.hosts else 0, **more)

    def total(self, agents: int) -> int:
        """The agents of the run: here, joined (--wait-for) and on the hosts."""
        if self.hosts:
            return agents + self.hosts * self.host_agents
        return self.wait_for if self.wait_for is not None else agents

    def head(self, n: int, s: dict, period_auto: bool) -> str:
        """The result line's start: the method and the network of the run."""
        return f"{self.method} N={n} P_delay={self.delay_prob} d_max={self.max_delay} seed={self.seed} period={s['timings']['period_ms']:g}ms{' (auto)' if period_auto else ''}"


def _up_oneshot(a: UpArgs) -> None:
    """swarm up --scenario trajopt: every agent plans the circle swap once."""
    from agent.admm import ADMMConfig
    from agent.qp_solvers import with_backend
    from bridge.delay import DelayConfig
    from sim.scenarios.trajopt import CircleSwapConfig
    from swarm.deploy import run_up
    from swarm.run.shared import SHARED
    from swarm.run.spec import OneShot, RunSpec

    _check("--safety", a.safety in ("on", "off"), a.safety, "on or off")
    _check("--on-agent-loss", a.on_agent_loss == "abort", a.on_agent_loss, "abort for --scenario trajopt (continue needs an MPC scenario: a trajopt result is every agent's final plan, one lost agent leaves none)")
    _check("--gui", not a.gui, a.gui, "only with an MPC scenario (circle, warehouse, drones): trajopt has no sim to show")
    agents = 8 if a.agents is None else a.agents
    period_ms, period_auto = _period(a.period_ms, DEFAULT_PERIOD_MS, *PERIOD_MS["trajopt"], "[10, 600000] ms")
    iterations = 30 if a.iterations is None else a.iterations

    _check_shared(a.method, agents, a.total(agents) if a.hosts else a.wait_for, a.delay_prob, a.drop_prob, a.seed)
    check_int("--iterations", iterations, 1, MAX_ITERATIONS)
    K = SHARED.scenario.K if a.horizon is None else check_int("--horizon", a.horizon, 2, MAX_HORIZON)
    _check_max_delay(a.max_delay, a.delay_prob, K)
    delay = DelayConfig(a.delay_prob, a.max_delay, a.drop_prob, a.seed)
    sc = CircleSwapConfig(**{**SHARED.scenario_kwargs(), "n_agents": a.total(agents), "K": K})
    admm = ADMMConfig(**{**SHARED.admm_kwargs(), "method": a.method, "d_max": delay.d_max, "r_min": sc.r_min, "solver": with_backend(SHARED.admm.solver, a.solver, "--solver")})
    plan = OneShot(scenario=sc, admm=admm, delay=delay, iterations=iterations)
    _policy_builds(a.method, admm.rho_x, admm.rho_u, admm.d_max)
    cfg = _preflight(a.config(RunSpec(plan), agents, period_ms, period_auto), a.listen)
    if not a.quiet:
        typer.echo(f"swarm up: run {a.run}, router on {cfg.listen}, output {cfg.out}")

    def describe(s: dict) -> list[str]:
        return [
            f"{status(s)}: {a.head(len(s['goal_errors']), s, period_auto)} solver={admm.solver.backend}  "
            f"cost={s['cost']:.3f}  min_sep={s['min_separation']:.3f}  collisions={s['collisions']}  max_goal_err={max(s['goal_errors']):.3f}  "
            f"{_traffic(s)}late={s['timings']['late_iterations']}  wall={s['timings']['wall_s']:.1f}s"
        ]

    _report(run_up(cfg), describe)


def _policy_builds(method: str, rho: float, mu: float, d_max: int) -> None:
    """The run's penalty policy is made once here, so that a plug-in that cannot serve is refused
    in one line before anything starts (every agent process makes its own the same way)."""
    from agent.policies import NOT_POLICIES, make_policy

    if method not in NOT_POLICIES:
        make_policy(method, rho, mu, d_max)


def _bound(tm: dict) -> str:
    """The result line's runtime cost: the step's compute bound (the agents' CPU over the cores) and
    the wall step over it, and the agents' CPU per iteration (median / p99)."""
    if tm.get("compute_bound_ms_mean") is None:
        return ""
    return f" bound={tm['compute_bound_ms_mean']:.0f}ms (x{tm['step_over_bound']:.1f})  cpu/it={tm['cpu_ms_median']:.1f}/{tm['cpu_ms_p99']:.1f}ms (median/p99)"


def _lengthened(s: dict) -> str:
    """The result line's note of a period lengthened while running (lock-step MPC)."""
    ch = (s.get("deploy") or {}).get("period_changes") or []
    return f" -> {ch[-1]['to_ms']:g}ms from step {ch[-1]['step'] + 1}" if ch else ""


def _up_mpc(a: UpArgs) -> None:
    """swarm up with an MPC scenario: the sim steps the world, every agent plans each control step."""
    from agent.qp_solvers import with_backend
    from agent.safety import SafetyConfig
    from bridge.delay import DelayConfig
    from sim.backend import BACKENDS
    from sim.scenarios.mpc import default_agents, make_scenario
    from swarm.deploy import run_up
    from swarm.run.spec import RecedingHorizon, RunSpec, SimOptions

    agents = default_agents(a.scenario) if a.agents is None else a.agents
    period_ms, period_auto = _period(a.period_ms, DEFAULT_MPC_PERIOD_MS, *PERIOD_MS["mpc"], "[1, 60000] ms for MPC")
    _check("--iterations", a.iterations is None, a.iterations, "only with --scenario trajopt (MPC: --admm-iters per step)")
    _check("--horizon", a.horizon is None, a.horizon, "only with --scenario trajopt (the MPC horizon is the scenario's)")
    _check_shared(a.method, agents, a.total(agents) if a.hosts else a.wait_for, a.delay_prob, a.drop_prob, a.seed)
    check_int("--admm-iters", a.admm_iters, 1, MAX_ADMM_ITERS)
    check_int("--k-neighbours", a.k_neighbours, 1, MAX_AGENTS)
    check_number("--cmd-timeout", a.cmd_timeout, 0.0, MAX_WAIT_S, lo_open=True, unit="s")
    _check("--backend", a.backend in BACKENDS, a.backend, f"one of {', '.join(BACKENDS)}")
    if a.time_limit is not None:
        check_number("--time-limit", a.time_limit, 0.0, MAX_SIM_S, lo_open=True, unit="s")
    # the scenario's horizon; a scenario plug-in that cannot serve is refused here, in one line
    _check_max_delay(a.max_delay, a.delay_prob, make_scenario(a.scenario, agents, a.seed).K)
    mpc = RecedingHorizon(scenario=a.scenario, n_agents=a.total(agents), method=a.method,
                          delay=DelayConfig(a.delay_prob, a.max_delay, a.drop_prob, a.seed), admm_iters=a.admm_iters, k_neighbours=a.k_neighbours,
                          backend=a.backend, time_limit=a.time_limit)
    mpc = replace(mpc, solver=with_backend(mpc.solver, a.solver, "--solver"), safety=SafetyConfig.of(a.safety))
    _policy_builds(a.method, mpc.rho_x, mpc.rho_u, mpc.delay.d_max)
    cfg = _preflight(a.config(RunSpec(mpc, SimOptions(realtime=a.realtime, cmd_timeout_s=a.cmd_timeout)), agents, period_ms, period_auto, gui=a.gui,
                              on_agent_loss=a.on_agent_loss, adapt_period=(period_auto if a.adapt_period is None else a.adapt_period) and not a.realtime), a.listen)
    if a.realtime and not period_auto and mpc.iters_per_step * period_ms > 75.0:
        typer.echo(f"note: {mpc.iters_per_step} iterations x {period_ms:g} ms exceed the 75 ms control period: every step's command will be late", err=True)
    if not a.quiet:
        typer.echo(f"swarm up: {a.scenario} MPC, run {a.run}, router on {cfg.listen}, output {cfg.out}")

    def describe(s: dict) -> list[str]:
        tm = s["timings"]
        capped = f"  capped={tm['capped_solves']}" if tm.get("capped_solves") is not None else ""
        lines = [
            f"{status(s)}: {a.scenario} {a.head(len(s['goal_errors']), s, period_auto)}{_lengthened(s)} {'realtime' if a.realtime else 'lock-step'} solver={mpc.solver.backend}  "
            f"{mpc_outcome(s)}{_traffic(s)}step={tm['mpc_step_ms_mean']:.0f}ms (mean wall){_bound(tm)}  late={tm['late_iterations']}{capped}  {safety_field(s)}wall={tm['wall_s']:.1f}s"
        ]
        al = s.get("agent_loss") or {}
        if al.get("events"):
            held = al.get("steps_held_in_fallback", {})
            lines.append(f"agent loss: robots lost {al['robots_lost']}, steps held in fallback {held}, not rejoined {al['not_rejoined']}, events {len(al['events'])}")
        return lines

    _report(run_up(cfg), describe)


def agent(
    connect: str = typer.Option(DEFAULT_LISTEN, "--connect", metavar="tcp/HOST:PORT", rich_help_panel=PANEL_NETWORK, help="The router of the run: the endpoint `swarm up` printed (router on ...)."),
    run: str = typer.Option(..., "--run", rich_help_panel=PANEL_NETWORK, help="Run id to join (the first line of `swarm up`)."),
    id: int | None = typer.Option(None, "--id", rich_help_panel=PANEL_RUNTIME, help="Agent id (>= 0); default: the lowest id not on the roster."),
    setup_timeout: float = typer.Option(600.0, "--setup-timeout", rich_help_panel=PANEL_RUNTIME, help="Seconds to wait for the run's setup (> 0)."),
    credentials: Path | None = typer.Option(None, "--credentials", rich_help_panel=PANEL_SECURITY, help="A secure run's credentials file for this agent (<out>/secure/agent-<id>.json from swarm up --secure); sets --id."),
    key: str | None = typer.Option(None, "--key", metavar="HEX", rich_help_panel=PANEL_SECURITY, help="The run's key, which seals every message (in the join command swarm up prints; or set SWARM_RUN_KEY). A secure run's credentials file holds it."),
) -> None:
    """Join a running `swarm up` as one more agent process, or (--id K, MPC with --on-agent-loss continue) rejoin as lost agent K."""
    from agent.node import run_node
    from swarm.core.lifecycle import init_zenoh_log
    from swarm.core.secure import agent_join
    from swarm.core.transport import check_endpoint, client_config
    import zenoh


    check_endpoint("--connect", connect)
    run = _run_id(run)
    if id is not None:
        check_int("--id", id, 0, MAX_AGENTS - 1, "(an agent id of the run: 0..n-1)")
    check_number("--setup-timeout", setup_timeout, 0.0, MAX_WAIT_S, lo_open=True, unit="s")
    creds, id = agent_join(credentials, id)  # bad files fail here, in one line, before any connection
    client_config(connect, creds, run)  # and a run mismatch, or tls/ without the run's CA
    seal = RunKey.from_hex(key) if key is not None else key_from_env()
    init_zenoh_log(terminal=True)  # its lines are not this command's output
    try:
        code = run_node(connect, run, id, None, setup_timeout, credentials=creds, seal=seal)
    except zenoh.ZError as e:  # the router refused us (or is not there): say so in one line
        why = re.sub(r"\s+at \S+\.rs:\d+\.?", "", str(e)).strip()  # no Rust source paths
        if "Unable to connect" in why and not _listening(connect):
            line = f"cannot join run {run}: no router answers at {connect} (is `swarm up --listen {connect}` running there?)"
        else:
            hint = "" if creds is not None else "; a secure run (swarm up --secure) admits only clients with --credentials"
            line = f"cannot join run {run} at {connect}: {why}{hint}"
        typer.echo(f"error: {line}", err=True)
        raise typer.Exit(EXIT_TREE_FAILED) from None
    raise typer.Exit(code)


def _recording(record: str, foxglove: bool, host: str, port: int, render: Path | None, scenario: str) -> tuple[str, int] | None:
    """--record and the live view, checked before anything starts: (host, port) to serve on, or None."""
    from swarm.recorder.modes import check_record_mode
    from swarm.recorder.viewer import check_serve

    check_record_mode("--record", record)
    _check("--render", render is None or record == "all" or scenario == "trajopt", render,
           "only with --record all for an MPC scenario (the animation is drawn from the recorded sim/state and cmd)")
    if not foxglove:
        return None
    _check("--foxglove", record != "none", True, "with --record all or viz (the live view is served by the recorder process, which --record none does not start)")
    check_serve(host, port)
    return host, port


def _period(text: str, default_ms: float, lo: float, hi: float, allowed: str) -> tuple[float, bool]:
    """--period-ms: (ms, auto). With auto the default stands until the agents' warm-up chooses."""
    if str(text).strip().lower() == "auto":
        return default_ms, True
    try:
        v = float(text)
    except ValueError:
        raise ConfigError("--period-ms", text, f"auto or a number of ms in {allowed}") from None
    _check("--period-ms", lo <= v <= hi, v, allowed)
    return v, False


def _listening(endpoint: str) -> bool:
    """Something accepts TCP connections at tcp/HOST:PORT (or tls/...): a router that refused us,
    rather than no router at all."""
    from swarm.core.transport import host_port
    import socket


    try:
        with socket.create_connection(host_port(endpoint), timeout=2.0):
            return True
    except OSError:
        return False


def register(app: typer.Typer) -> None:
    app.command("up")(up)
    app.command("agent")(agent)


def main(argv: list[str] | None = None) -> int:
    """Standalone entry with the house error handling."""
    from swarm.cli import main as cli_main

    return cli_main(argv)


if __name__ == "__main__":
    import sys

    sys.exit(main())
