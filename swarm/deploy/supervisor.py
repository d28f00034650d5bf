"""`swarm up`: the supervisor that owns a whole deployed run.

It opens the embedded Zenoh router (this process's session, router mode), spawns the recorder,
the proxy, for a receding horizon the sim process, and N agent processes; waits for the
roster; sends setup and start on the control key; shows live progress; collects the agents'
final plans (one-shot) or the sim's executed trajectories (receding horizon) and writes the
outputs beside run.mcap. The tree ends on completion, on SIGINT / SIGTERM and when any child or
agent dies (except an agent lost under `--on-agent-loss continue`). Every wait has a deadline.
"""

from __future__ import annotations

import queue
import re
import shutil
import threading
import time
import traceback
from contextlib import suppress
from dataclasses import replace
from pathlib import Path

import zenoh

from swarm.core import keys
from swarm.core.keys import PROXY, RECORDER, SIM, SUPERVISOR
from swarm.core.lifecycle import ShutdownFlag
from swarm.core.seal import RunKey, key_from_env
from swarm.core.transport import seal_of
from swarm.core.wire import Shapes, Stamper
from swarm.deploy import outputs, startup
from swarm.deploy.adapt import PeriodAdapter
from swarm.deploy.config import EXIT_INTERRUPTED, EXIT_OK, EXIT_TREE_FAILED, UpConfig, UpResult, router_of
from swarm.deploy.events import Crashed, Inlet, NodeState
from swarm.deploy.live import LiveRun
from swarm.deploy.progress import ProgressView
from swarm.deploy.roster import AgentLoss
from swarm.deploy.tree import ProcessTree
from swarm.deploy.watch import Interrupted, TreeFailure, Watch, crash_detail
from swarm.run.build import build_scenario

__all__ = ["Interrupted", "Supervisor", "TreeFailure", "run_up"]

class Supervisor:
    def __init__(self, cfg: UpConfig, stop: ShutdownFlag | None = None, console=None) -> None:
        self.cfg, self.stop = cfg, stop or ShutdownFlag()
        self.schedule = cfg.schedule  # with the run's robot count once the roster is known
        self.receding = cfg.spec.receding
        self.events: queue.Queue = queue.Queue()
        self.key = key_from_env() or RunKey.new()  # seals every message of the run (swarm/core/seal.py)
        self.inlet = Inlet(cfg.run, self.events, self.key)
        self.live = LiveRun(cfg.n_expected)
        self.tree = ProcessTree(cfg.run, cfg.out / "logs", cfg.connect)
        self.tree.run_key = self.key
        self.loss = AgentLoss(cfg.on_agent_loss)
        self.stamper = Stamper(cfg.run, SUPERVISOR)
        s = self.schedule
        title = f"{s.scenario}  {s.method}  N={cfg.n_expected}" if self.receding else f"{s.method}  N={cfg.n_expected}"
        self.view = ProgressView(self.live, cfg.run, cfg.progress, self.receding, 0 if self.receding else s.iterations, title, self.tree.pids, console, cfg.period_s * 1e3)
        self.session: zenoh.Session | None = None
        self.t_start = time.monotonic()
        self.wall_s: float | None = None  # set when the run is over (sent on `finish`)
        self.security = None  # swarm.core.secure.SecureSetup of a --secure run
        # run.mcap, then run.K.mcap of each restarted recorder; none with --record none
        self.recordings: list[Path] = [cfg.out / "run.mcap"] if cfg.record != "none" else []
        self._setup_msg: dict | None = None
        self._start_msg: dict | None = None
        self.failure_detail: dict = {}  # summary.json's failure_detail of a failed tree
        self.ending: dict | None = None  # how the run ended when not by itself (interrupted, a failure), for the finish facts
        self.watch = Watch(self.events, self.live, self.tree, self.loss, self.view, self.stop, self.recordings, cfg.out, self._send_to)

    @property
    def n(self) -> int:
        return self.live.n

    def control(self, cmd: str, **payload) -> None:
        key, data = keys.control_key(self.cfg.run), self.stamper.make("control", "all", -1, {"cmd": cmd, **payload})
        self.session.put(key, data, attachment=seal_of(self.key, key, data), congestion_control=zenoh.CongestionControl.BLOCK)

    def _send_to(self, cmd: str, agent: int) -> None:
        self.control(cmd, **(self._setup_msg if cmd == "setup" else self._start_msg), to=agent)

    # ---- the run ------------------------------------------------------------------------------------
    def run(self) -> UpResult:
        cfg = self.cfg
        created = not cfg.out.exists()
        cfg.out.mkdir(parents=True, exist_ok=True)
        try:
            self.session = zenoh.open(self._router_config())
        except Exception as e:  # zenoh raises a plain ZError when the port is taken (after the preflight's probe)
            if created:  # nothing ran: no folder is left behind (a secure run's credentials were all it held)
                shutil.rmtree(cfg.out, ignore_errors=True)
            why = re.sub(r"\s+at \S+\.rs:\d+\.?", "", str(e)).strip()  # no Rust source paths
            return UpResult(EXIT_TREE_FAILED, f"cannot open the router on {cfg.listen}: {why}")
        try:
            code, reason = self._run()
            try:
                result = self._outputs(code, reason)
            except Exception as e:  # noqa: BLE001 - the run is over; its verdict must still come out
                result = UpResult(EXIT_TREE_FAILED, f"writing the outputs failed: {type(e).__name__}: {e}")
            try:  # the agents that joined from elsewhere exit with the run's verdict (after the recording ends)
                self.control("verdict", code=result.code, reason=result.reason)
            except Exception as e:  # noqa: BLE001 - they then say that none came
                print(f"the verdict could not be sent to joined agents: {type(e).__name__}: {e}", flush=True)
            return result
        finally:  # always: a Zenoh session left open keeps the interpreter from exiting (a futex wait)
            with suppress(Exception):
                self.session.close()

    def _run(self) -> tuple[int, str]:
        """The run from the router's first subscription to the tree's shutdown: (exit code, reason).
        Any exception of the supervisor itself ends the tree too, as a failure that names it."""
        cfg, s = self.cfg, self.session
        reason, code = "", EXIT_OK
        hook = threading.excepthook  # a thread of this process that dies (the live view's) ends the tree, by name
        threading.excepthook = lambda a: self.events.put(Crashed(a.thread.name if a.thread else "a thread", a.exc_value))
        try:
            # held for the whole run: zenoh undeclares a subscriber or token when it is dropped
            self._declared = [
                s.declare_subscriber(keys.metrics_key(cfg.run, "*"), self.inlet.on_metrics),
                s.declare_subscriber(keys.section_pattern(cfg.run, "decision"), self.inlet.on_decision),
                s.liveliness().declare_subscriber(keys.roster_pattern(cfg.run), self.inlet.on_roster, history=True),
                s.liveliness().declare_token(keys.roster_key(cfg.run, SUPERVISOR)),
                s.liveliness().declare_token(keys.sealed_key(cfg.run)),
            ]
            code, reason = self._receding() if self.receding else self._one_shot()
        except Interrupted as e:
            code, reason = EXIT_INTERRUPTED, f"interrupted ({e})"
        except TreeFailure as e:
            code, reason, self.failure_detail = EXIT_TREE_FAILED, str(e), e.detail
        except Exception as e:  # noqa: BLE001 - a fault of the supervisor: the tree ends, and says why
            code, reason, self.failure_detail = EXIT_TREE_FAILED, f"the supervisor failed: {type(e).__name__}: {e}", crash_detail(e, "up")
            traceback.print_exc()
        finally:
            if code != EXIT_OK:  # in the finish message's deploy facts, so the recording knows too
                self.ending = {"code": code, "reason": reason, "detail": self.failure_detail or {}}
            self.shutdown()
            threading.excepthook = hook
        return code, reason

    def _outputs(self, code: int, reason: str) -> UpResult:
        cfg = self.cfg
        code, reason, summary, paths = outputs.finish(cfg.out, cfg.run, replace(cfg.spec, schedule=self.schedule), self.n, self.live, self.deploy_facts(),
                                                      bool(self.tree.restarts.get(RECORDER)), self.recordings, cfg.render, code, reason, self.view.say,
                                                      self.failure_detail)
        logs = cfg.out / "logs"
        return UpResult(code, reason, summary, paths, outputs.end_pids_line(self.tree, self.loss, cfg.progress), logs if logs.is_dir() else None)

    def _router_config(self) -> zenoh.Config:
        conf, self.security = router_of(self.cfg, self.view.say, self.key)
        self.tree.credentials = self.security
        return conf

    def _one_shot(self) -> tuple[int, str]:
        cfg, lv = self.cfg, self.live
        ids = startup.spawn(self, with_sim=False)
        self.schedule = plan = replace(self.schedule, scenario=replace(self.schedule.scenario, n_agents=self.n))
        ready = lambda: all(lv.status.get(str(i)) in (NodeState.READY, NodeState.FINISHED) or i in lv.metrics for i in ids)
        startup.setup_until(self, ready, replace(cfg.spec, schedule=plan).to_dict(), lambda: f"agents not ready within {cfg.wait_timeout_s:.0f} s: {[i for i in ids if lv.status.get(str(i)) != NodeState.READY]}")
        cfg = self.cfg  # with the period chosen (--period-ms auto)
        epoch = time.time_ns() + int(cfg.start_lead_s * 1e9)
        period_ns = int(round(cfg.period_s * 1e9))
        start = dict(epoch_ns=epoch, period_ns=period_ns, iterations=plan.iterations, phases=cfg.phases.as_list(), n_agents=self.n)
        self.control("start", **start)
        self.view.say(f"started: {self.n} agents, period {cfg.period_s * 1e3:.0f} ms, {plan.iterations} iterations")
        self.view.start()
        end = epoch / 1e9 + plan.iterations * cfg.period_s
        while len(lv.finals) < self.n:
            if not lv.metrics and time.time_ns() < epoch + 3 * period_ns:
                self.control("start", **start)  # idempotent: late receivers simply begin late
            self.watch.pump(0.2)
            if time.time() > end + max(10.0, 5 * cfg.period_s):
                raise TreeFailure(f"no final plan from agents {[i for i in ids if i not in lv.finals]} {max(10.0, 5 * cfg.period_s):.0f} s after the last iteration")
        return EXIT_OK, ""

    def _receding(self) -> tuple[int, str]:
        """Receding horizon: the sim publishes every step's state, agents plan and command."""
        cfg, lv = self.cfg, self.live
        self._declared.append(self.session.declare_subscriber(keys.sim_state_key(cfg.run), self.inlet.on_state))
        ids = startup.spawn(self, with_sim=True)
        self.schedule = mpc = replace(self.schedule, n_agents=self.n)
        sc = build_scenario(mpc, self.n)
        self.view.set_task(sc)  # the live line's step total and the task's progress
        self.inlet.state_shapes = Shapes(sc.K, sc.model.nx, sc.model.nu, n=sc.n)
        ready = lambda: lv.status.get(SIM) == NodeState.READY and all(lv.status.get(str(i)) == NodeState.READY for i in ids)
        late = lambda: [w for w in [SIM, *map(str, ids)] if lv.status.get(w) != NodeState.READY]
        startup.setup_until(self, ready, replace(cfg.spec, schedule=mpc).to_dict(), lambda: f"not ready within {cfg.wait_timeout_s:.0f} s: {late()}")
        cfg = self.cfg  # with the period chosen (--period-ms auto)
        period_ns = int(round(cfg.period_s * 1e9))
        self._start_msg = start = dict(epoch_ns=time.time_ns(), period_ns=period_ns, iterations=mpc.iters_per_step, phases=cfg.phases.as_list(), n_agents=self.n)
        self.control("start", **start)
        self.loss.started = True
        mode = "realtime" if cfg.spec.sim.realtime else "lock-step"
        self.view.say(f"started: {mpc.scenario} MPC, {self.n} agents, {mpc.method}, {mpc.iters_per_step} iterations per step, period {cfg.period_s * 1e3:.1f} ms, {mode}, {mpc.backend}")
        self.view.start()
        # a lock-step is bounded by its iterations plus the command timeout; anything longer is a hang
        stall_s = 30.0 + cfg.spec.sim.cmd_timeout_s + 2 * mpc.iters_per_step * cfg.period_s
        adapt = PeriodAdapter.for_run(period_ns, mpc.iters_per_step, cfg.phases) if cfg.adapt_period and not cfg.spec.sim.realtime else None
        last_seen, last_t = -1, time.monotonic()
        while lv.sim_final is None:
            self.watch.pump(0.2)
            change = adapt.check(lv.metrics, lv.step) if adapt is not None else None
            if change is not None:  # announced, and in the recording (a control message)
                self.control("period", period_ns=change.to_ns, reason=change.say())
                lv.period_changes.append(change.as_dict())
                print(change.say(), flush=True)  # even with --quiet: the run is no longer at the period it was started with
                self.view.period_ms = change.to_ns / 1e6
                stall_s = 30.0 + cfg.spec.sim.cmd_timeout_s + 2 * mpc.iters_per_step * change.to_ns / 1e9
            step = lv.step if lv.step is not None else -1
            if step != last_seen:
                last_seen, last_t = step, time.monotonic()
            elif time.monotonic() - last_t > stall_s:
                raise TreeFailure(f"the sim made no progress for {stall_s:.0f} s (last step {step})")
        # the agents send their finals once they see the last (done) state; a lost one never does
        deadline = time.monotonic() + 10.0
        while not {i for i in ids if str(i) not in self.loss.lost} <= set(lv.finals) and time.monotonic() < deadline:
            self.watch.pump(0.1)
        return EXIT_OK, ""

    # ---- shutdown -----------------------------------------------------------------------------------
    def shutdown(self) -> None:
        """Stop everything in order (agents + proxy + sim, then the recorder); a few seconds in all."""
        self.tree.note_cpu()  # the run's work is over: what each process spent on it, before any stops
        self.view.stop()
        self.tree.expect_exits()
        kids = self.tree.children
        with suppress(Exception):  # shutting down whatever happens: the session may be gone
            self.control("stop", reason="run over")
        self.tree.reap([c for r, c in kids.items() if r != RECORDER], grace_s=2.0)
        self.wall_s = time.monotonic() - self.t_start
        with suppress(Exception):
            self.control("finish", reason="run over", deploy=self.deploy_facts())
        # the last messages (every agent that joined sends a final, the proxy its stats) reach the
        # recorder too: the live summary waits for them so that it equals the recorded one
        self.watch.settle(self._last_words_in, 0.3, 3.0)
        if RECORDER in kids:
            self.tree.drain(kids[RECORDER], self.recordings[-1])

    def _last_words_in(self) -> bool:
        joined = {int(w) for w in self.live.ever if w.isdigit() and w not in self.loss.lost}
        return (PROXY not in self.tree.children or bool(self.live.proxy_stats)) and joined <= set(self.live.finals)

    def deploy_facts(self) -> dict:
        wall = self.wall_s if self.wall_s is not None else time.monotonic() - self.t_start
        return outputs.deploy_facts(self.cfg, self.security, self.tree, self.live, self.loss, wall, self.ending)


def run_up(cfg: UpConfig, stop: ShutdownFlag | None = None) -> UpResult:
    return Supervisor(cfg, stop).run()
