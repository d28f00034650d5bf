"""The simulation as its own OS process: one world, the MPC steps, the run's verdict (docs/architecture.md §5).

Every control step the sim publishes the observation on `swarm/<run>/sim/state` (step, sim
time, every robot's state, goals, the wall time at which the step's first ADMM iteration
starts, progress), collects each robot's command from `swarm/<run>/cmd/<id>`, applies it
(or the robot's fallback when the command is missing or its local solve failed; counted),
steps the world, detects collisions, runs the scenario's task logic, and ends the run on
done / collision / time limit with a last state (`done`) and a `sim_final` message that
carries the executed trajectories and the metrics (the supervisor writes summary.json and
trajectories.npz from it). Lock-step by default; `realtime` paces the steps to the wall clock.
"""

from __future__ import annotations

import queue
import sys
import time

import numpy as np
import zenoh

from agent.safety import outcome_of
from sim.episode import Episode
from sim.world import Z_CAR, _colour
from swarm.core.errors import MessageError
from swarm.core.keys import SIM, SUPERVISOR, control_key, metrics_key, roster_key, sim_state_key
from swarm.core.lifecycle import InboxLoop, ShutdownFlag, Stopped, guarded, node_main, node_parser, run_lifecycle
from swarm.core.seal import Replays, RunKey
from swarm.core.transport import client_config, opened, seal_of, undeclare_all
from swarm.core.wire import MAX_AGE, RejectCounter, Shapes, Stamper, decode, outside_window
from swarm.run.build import build_scenario, make_world, world_summary
from swarm.run.spec import RecedingHorizon, RunSpec, SimOptions

__all__ = ["sim_episode", "SimNode", "run_sim", "main", "FUTURE_SLACK", "MAX_AGE"]

# the counter window (swarm/envelope.py) on commands' steps: at most the next step ahead (an
# agent that saw the state early); older than MAX_AGE steps is "stale"
FUTURE_SLACK = 1

def sim_episode(mpc, n: int | None, gui: bool = False) -> Episode:
    """The world of an MPC run as the sim process steps it: the run's scenario, its backend."""
    sc = build_scenario(mpc, n)
    return Episode(sc, make_world(mpc.backend, sc, gui=gui))


class SimNode(InboxLoop):
    """The loop of the sim process. Zenoh callbacks only enqueue; the world lives on one thread."""

    def __init__(self, session: zenoh.Session, run: str, stop: ShutdownFlag, parent_pid: int | None = None, gui: bool = False, seal: RunKey | None = None) -> None:
        self.session, self.run, self.stop, self.parent_pid = session, run, stop, parent_pid
        self.gui, self.seal = gui, seal
        self.sealed = seal is not None  # then every setup is the supervisor's (swarm/core/lifecycle.py wait_setup)
        self.inbox: queue.Queue = queue.Queue()
        self.rejected = RejectCounter()
        self.replays = Replays()
        self.stamper = Stamper(run, SIM)
        self.shapes: Shapes | None = None
        self.n = 0
        self.period_ns = 0  # the iteration period, from the start message (or a later `period` control)
        self.live: set[int] = set()
        self.cmds: dict[int, dict[int, dict]] = {}  # robot -> step -> payload (newest per step)
        self.plans: dict[int, np.ndarray] = {}  # latest planned horizon per robot (for pictures)
        self.received = 0
        self.late_cmds = 0
        self.stepper: Episode | None = None
        self.mpc = None  # the run's RecedingHorizon, from the setup
        self.step_ms: list[float] = []
        self._subs: list = []
        self._token = None
        self._state_pub = None
        self._debug_lines: dict[int, list[int]] = {}
        self.stop_cmd = False
        # agent loss (swarm up --on-agent-loss continue): a robot whose agent's token went during
        # the run is held in fallback and not waited for until that agent (re)joins with a
        # `join` command; every loss / token back / rejoin is an event, steps held are counted
        self.running = False
        self.gone: set[int] = set()
        self.loss_events: list[dict] = []
        self.steps_held: dict[int, int] = {}

    # ---- transport -------------------------------------------------------------------------------
    def open(self) -> None:
        s, q = self.session, self.inbox
        self._subs.append(s.declare_subscriber(f"swarm/{self.run}/cmd/*", guarded(self._on_cmd, q)))
        self._subs.append(s.declare_subscriber(control_key(self.run), guarded(self._on_control, q)))
        self._subs.append(s.liveliness().declare_subscriber(f"swarm/{self.run}/roster/*", guarded(self._on_roster, q), history=True))
        self._state_pub = s.declare_publisher(sim_state_key(self.run), congestion_control=zenoh.CongestionControl.BLOCK)
        self._metrics_pub = s.declare_publisher(metrics_key(self.run, SIM), congestion_control=zenoh.CongestionControl.BLOCK)
        self._token = s.liveliness().declare_token(roster_key(self.run, SIM))

    def close(self) -> None:
        undeclare_all([self._token], self._subs)
        self._token = None
        self._subs.clear()

    def _on_cmd(self, sample: zenoh.Sample) -> None:
        shapes = self.shapes
        if shapes is None:
            self.rejected.add(MessageError("early", "cmd before setup"))
            return
        try:
            key, data = opened(self.seal, sample)
            env = decode(data, run=self.run, key=key, shapes=shapes)
            self.replays.check(env.src, env.seq)
            if isinstance(env.src, str) or not (0 <= env.src < self.n):
                raise MessageError("src", f"cmd from {env.src!r}, robots are 0..{self.n - 1}")
            if "step" not in env.payload or "ok" not in env.payload:
                raise MessageError("schema", "an MPC cmd needs step and ok")
        except MessageError as e:
            self.rejected.add(e)
            return
        self.inbox.put(("cmd", env))

    def _on_control(self, sample: zenoh.Sample) -> None:
        try:
            key, data = opened(self.seal, sample)
            env = decode(data, run=self.run, key=key)
            self.replays.check(env.src, env.seq)
        except MessageError as e:
            self.rejected.add(e)
            return
        self.inbox.put(("control", env.payload))

    def _on_roster(self, sample: zenoh.Sample) -> None:
        who = str(sample.key_expr).rsplit("/", 1)[-1]
        if who.isdigit():
            self.inbox.put(("roster", (int(who), sample.kind == zenoh.SampleKind.PUT)))

    def publish(self, kind: str, payload: dict) -> None:
        data = self.stamper.make(kind, SUPERVISOR, -1, payload)
        self._metrics_pub.put(data, attachment=seal_of(self.seal, metrics_key(self.run, SIM), data))

    def publish_state(self, done: bool, epoch_ns: int, reason: str = "") -> None:
        st = self.stepper
        p = {
            "x": st.states,
            "t": float(st.sim.time),
            "step": st.step,
            "goals": st.task.goals,
            "done": done,
            "epoch_ns": int(epoch_ns),
            "reached": st.reached(),
            "fallbacks": st.fallbacks,
            "active": self.awaited(),
            "period_ns": int(self.period_ns),
        }
        if reason:
            p["reason"] = reason
        data = self.stamper.make("state", "all", st.step, p)
        self._state_pub.put(data, attachment=seal_of(self.seal, sim_state_key(self.run), data))

    # ---- waiting ---------------------------------------------------------------------------------
    def _handle(self, item, control: list | None) -> None:
        kind, body = item
        if kind == "cmd":
            i, p = int(body.src), body.payload
            now = self.stepper.step if self.stepper is not None else 0
            # a command is for the step being planned (or, realtime, a recent one): one far
            # ahead would wait in self.cmds forever, one far behind is never applied
            why = outside_window(p["step"], now, ahead=FUTURE_SLACK)
            if why is not None:
                self.rejected.add(MessageError(why, f"cmd of robot {i} for step {p['step']}, sim at step {now}"))
                return
            self.received += 1
            self.cmds.setdefault(i, {})[p["step"]] = p
            if "x" in p:
                self.plans[i] = p["x"]
            if p.get("join") and i in self.gone and i in self.live:
                self.gone.discard(i)
                self._loss_event(i, "rejoined")
        elif kind == "roster":
            i, alive = body
            (self.live.add if alive else self.live.discard)(i)
            # once the run is being stopped, agents leave as told: no loss
            if self.running and 0 <= i < self.n and not (self.stop_cmd or self.stop.is_set()):
                if not alive and i not in self.gone:
                    self.gone.add(i)
                    self._loss_event(i, "lost")
                elif alive and i in self.gone:
                    self._loss_event(i, "token_back")
        elif kind == "control":
            if body.get("cmd") in ("stop", "finish"):
                self.stop_cmd = True
            elif body.get("cmd") == "period" and isinstance(body.get("period_ns"), int) and body["period_ns"] > 0:
                self.period_ns = body["period_ns"]  # lock-step: from the next step on (swarm/deploy/adapt.py)
            elif control is not None and "to" not in body:  # `to`: for one rejoining agent
                control.append(body)

    def _loss_event(self, i: int, what: str) -> None:
        st = self.stepper
        self.loss_events.append({"robot": i, "event": what, "step": st.step, "sim_t": float(st.sim.time), "wall_ns": time.time_ns()})
        print(f"robot {i}: {what} at step {st.step}", flush=True)

    def awaited(self) -> list[int]:
        """Robots whose command this step waits for: token present, not lost (or rejoined since)."""
        return [i for i in range(self.n) if i in self.live and i not in self.gone]

    # ---- the run ---------------------------------------------------------------------------------
    def setup(self, body: dict) -> None:
        spec = RunSpec.from_dict(body.get("config", {}), expect=RecedingHorizon)
        mpc, opts = spec.schedule, spec.sim
        self.opts: SimOptions = opts
        self.mpc = mpc
        self.stepper = sim_episode(mpc, body.get("n_agents"), gui=self.gui)
        sc = self.stepper.sc
        self.n = sc.n
        self.iters = mpc.iters_per_step
        self.shapes = Shapes(sc.K, sc.model.nx, sc.model.nu, n=sc.n)

    def _cmd_for(self, i: int, s: int, last_applied: dict[int, int]):
        """Lock-step: this step's command. Realtime: the newest command not applied yet.
        Commands for this or earlier steps that are not applied now never will be (late)."""
        by = self.cmds.get(i, {})
        cand = [k for k in by if k <= s]
        if self.opts.realtime:
            newer = [k for k in cand if k > last_applied.get(i, -1)]
            pick = max(newer) if newer else None
        else:
            pick = s if s in by else None
        p = by.get(pick) if pick is not None else None
        for k in cand:
            self.late_cmds += int(k != pick)
            del by[k]
        if p is None:
            return None
        last_applied[i] = pick
        return p["u"], bool(p["ok"]), outcome_of(p)

    def loop(self, period_ns: int) -> None:
        st, opts = self.stepper, self.opts
        lead = int(opts.lead_ms * 1e6)
        dt_ns = int(round(st.model.dt * 1e9))
        self.period_ns = period_ns
        last_applied: dict[int, int] = {}
        t0 = time.time_ns() + lead
        self.running = True
        while not st.over:
            s = st.step
            period_ns = self.period_ns  # the supervisor may lengthen it (lock-step); a step keeps the one it was published with
            window = self.iters * period_ns
            now = time.time_ns()
            tick = t0 + s * dt_ns if opts.realtime else now
            if opts.realtime and now < tick:
                self.pump(tick)
            pub = time.time_ns()
            # the first step waits one more period: first solves and imports are cold
            self.publish_state(False, max(pub, tick) + lead + (period_ns if s == 0 else 0))
            if opts.realtime:
                self.pump(tick + dt_ns)
            else:
                deadline = pub + lead + window + (period_ns if s == 0 else 0) + int(opts.cmd_timeout_s * 1e9)
                self.pump(deadline, lambda: all(s in self.cmds.get(i, {}) for i in self.awaited()))
            # lock-step: state out -> last command in; realtime: tick to tick (the pacing)
            self.step_ms.append((time.time_ns() - (tick if opts.realtime else pub)) / 1e6)
            cmds = [self._cmd_for(i, s, last_applied) for i in range(self.n)]
            for i in self.gone:
                self.steps_held[i] = self.steps_held.get(i, 0) + 1
            st.apply(cmds)
            self._picture()
        self.publish_state(True, time.time_ns(), st.reason)

    def _picture(self) -> None:
        st = self.stepper
        if self.gui and hasattr(st.sim, "p"):
            try:
                self._draw_plans()
            except Exception as e:  # a drawing problem in the window must not end the run
                print(f"plan drawing failed: {e}", file=sys.stderr)

    def _draw_plans(self) -> None:
        """Each robot's planned horizon as debug lines in the PyBullet window."""

        st = self.stepper
        p, cid = st.sim.p, st.sim.cid
        for i, x in self.plans.items():
            q = x[:, list(st.sc.model.pos_idx)]
            pts = [[float(a[0]), float(a[1]), float(a[2]) if len(a) == 3 else Z_CAR] for a in q]
            old = self._debug_lines.get(i, [])
            c = _colour(i, st.n)[:3]
            self._debug_lines[i] = [
                p.addUserDebugLine(a, b, c, 2, replaceItemUniqueId=old[k] if k < len(old) else -1, physicsClientId=cid) for k, (a, b) in enumerate(zip(pts[:-1], pts[1:]))
            ]

    def final(self) -> None:
        st = self.stepper
        x, u, g = st.trajectories()
        m = world_summary(self.mpc, st)
        sm = self.step_ms
        m["late_commands"] = self.late_cmds
        m["agent_loss"] = {
            "events": self.loss_events,
            "robots_lost": sorted({e["robot"] for e in self.loss_events if e["event"] == "lost"}),
            "steps_held_in_fallback": {str(i): n for i, n in sorted(self.steps_held.items())},
            "not_rejoined": sorted(self.gone),
        }
        m["sim_messages"] = {"received_cmds": self.received, "sent_states": st.step + 1}
        m["timings"] = {
            "mpc_step_ms_mean": float(np.mean(sm)) if sm else None,
            "mpc_step_ms_median": float(np.median(sm)) if sm else None,
            "mpc_step_ms_p95": float(np.percentile(sm, 95)) if sm else None,
            "realtime": self.opts.realtime,
        }
        self.publish("sim_final", {"x": x, "u": u, "goals": g if len(g) else st.task.goals[None], "metrics": m, "rejected": self.rejected.as_dict()})


def run_sim(connect: str, run: str, parent_pid: int | None = None, gui: bool = False, setup_timeout_s: float = 600.0, stop: ShutdownFlag | None = None, credentials=None,
            seal: RunKey | None = None) -> int:
    """Join run `run` as its simulation and step it until the run ends. Exit code."""
    stop = stop or ShutdownFlag()
    with zenoh.open(client_config(connect, credentials, run)) as session:
        node = SimNode(session, run, stop, parent_pid, gui, seal)
        node.open()

        def work() -> str:
            node.publish("status", {"state": "joined", "detail": "sim"})
            node.wait_setup(node.setup, setup_timeout_s)
            node.publish("status", {"state": "ready", "detail": f"{node.stepper.sc.name}, {node.n} robots, {node.mpc.backend}"})
            start = node.wait_control("start", 60.0)
            try:
                node.loop(int(start["period_ns"]))
            except Stopped:  # the run was stopped (interrupted, a process failed): the world so far
                if node.stepper is not None and node.stepper.step > 0:
                    node.stepper.stopped = True
                    node.final()
                raise
            node.final()
            return f"{node.stepper.step} steps, {node.stepper.reason}"

        def shutdown() -> None:
            if node.stepper is not None:
                node.stepper.shutdown()

        return run_lifecycle(node, stop, work, on_close=shutdown)


def main(argv: list[str] | None = None) -> int:
    ap = node_parser("swarm-sim", __doc__)
    ap.add_argument("--gui", action="store_true")
    ap.add_argument("--setup-timeout", type=float, default=600.0)
    return node_main(ap, argv, lambda a: run_sim(a.connect, a.run, a.parent_pid, a.gui, a.setup_timeout, credentials=a.credentials, seal=a.seal))


if __name__ == "__main__":
    sys.exit(main())
