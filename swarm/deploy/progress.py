"""Live progress of `swarm up`: a rich table on a terminal, plain lines otherwise."""

from __future__ import annotations

import time

import numpy as np

from swarm.deploy.events import NodeState
from swarm.deploy.live import LiveRun
from swarm.recorder.iteration import stale_values

__all__ = ["ProgressView"]


def _duration(s: float) -> str:
    """12s, 8m20s, 1h05m."""
    s = int(round(s))
    if s < 60:
        return f"{s}s"
    if s < 3600:
        return f"{s // 60}m{s % 60:02d}s"
    return f"{s // 3600}h{s % 3600 // 60:02d}m"


class ProgressView:
    """Shows a LiveRun. `title` is the run's one-line header (scenario, method, N)."""

    BEHIND_WINDOW = 10  # an agent is shown as behind when one of its last this-many iterations was late

    def __init__(self, live: LiveRun, run: str, enabled: bool, receding: bool, iterations: int, title: str, pids, console=None, period_ms: float | None = None) -> None:
        self.live, self.run, self.enabled, self.receding = live, run, enabled, receding
        self.iterations, self.title, self.pids, self.console = iterations, title, pids, console
        self._table = None
        self._last = None  # the last table drawn: shown again if a refresh races an update
        self._printed = 0
        self._printed_step = -1
        self.t0: float | None = None  # wall clock at the start
        self.period_ms = period_ms  # the iteration period, for the "behind" rows
        # a receding horizon's step total and what the sim's progress count counts (set_task)
        self.steps: int | None = None
        self.counts, self.needed = "reached", None

    def set_task(self, sc) -> None:
        """What the live line shows of an MPC scenario (sim/scenarios/mpc.py): its control steps
        and its progress against what its task needs (robots home; deliveries in the warehouse)."""
        task = sc.task_logic()
        self.steps, self.counts, self.needed = sc.steps, task.counts, task.needed

    def say(self, text: str) -> None:
        if self.enabled:
            print(text, flush=True)

    def start(self) -> None:
        """The live table, when the output is a terminal."""
        if not self.enabled:
            return
        from rich.console import Console
        from rich.live import Live

        self.t0 = time.monotonic()
        console = self.console or Console()
        if console.is_terminal:
            # redrawn on every refresh, not only on new data: the clocks move while the run waits
            self._table = Live(console=console, refresh_per_second=2, transient=False, get_renderable=self._safe_render)
            self._table.start()

    def stop(self) -> None:
        if self._table is not None:
            self._table.stop()
            self._table = None

    def _safe_render(self):
        try:
            self._last = self.render()
        except RuntimeError:  # the supervisor thread changed a dict mid-draw: the last table, once more
            pass
        return self._last

    def clocks(self) -> str:
        """Elapsed wall time, and for a receding horizon the sim time and real-time factor."""
        if self.t0 is None:
            return ""
        wall = time.monotonic() - self.t0
        if not self.receding:
            return f"wall {wall:.0f}s"
        t = float((self.live.sim_state or {}).get("t", 0.0))
        rt = t / wall if wall > 0 else 0.0
        return f"wall {wall:.0f}s  sim {t:.2f}s  ({rt:.2f}x real time)" if rt >= 0.01 or rt == 0 else f"wall {wall:.0f}s  sim {t:.2f}s  ({rt:.1g}x real time)"

    def left(self) -> str:
        """The wall time the steps still to go take at the mean wall time per step so far: the most
        the run has left (it ends sooner when its task is done)."""
        st = self.live.sim_state or {}
        step = st.get("step") or 0
        if self.t0 is None or self.steps is None or step <= 0 or st.get("done") or step >= self.steps:
            return ""
        per = (time.monotonic() - self.t0) / step
        return f"at most {_duration((self.steps - step) * per)} left ({per:.2f} s/step)"

    def head(self) -> str:
        """A receding horizon's progress: step of the total, sim time, the task's count, fallbacks."""
        st = self.live.sim_state or {}
        of = f"/{self.steps}" if self.steps is not None else ""
        return f"step {st.get('step', '-')}{of}  t={st.get('t', 0.0):.2f}s  {self.counts} {st.get('reached', 0)}/{self.needed or self.live.n}  fallbacks {st.get('fallbacks', 0)}"

    def behind(self) -> list[str]:
        """One warning per agent late in its recent iterations: its compute against the period."""
        out = []
        for i, m in sorted(self.live.metrics.items()):
            recent = [m[t] for t in sorted(m)[-self.BEHIND_WINDOW :]]
            late = sum(int(r.late) for r in recent)
            if late:
                per = f" vs period {self.period_ms:.0f} ms" if self.period_ms else ""
                out.append(f"agent {i} behind: {late} of its last {len(recent)} iterations late, compute {max(r.compute_ms for r in recent):.0f} ms{per}")
        return out

    def update(self) -> None:
        lv = self.live
        if self._table is not None:
            return  # the table redraws itself
        elif self.enabled and self.receding:
            st = lv.sim_state
            if st is not None and "step" in st and (st["step"] // 10 > self._printed_step // 10 or st.get("done")) and st["step"] != self._printed_step:
                self._printed_step = st["step"]
                print(f"{self.head()}  {self.clocks()}  {self.left()}".rstrip(), flush=True)
        elif self.enabled:
            t_done = lv.iteration_done()
            if t_done > self._printed:
                self._printed = t_done
                print(f"iteration {t_done}/{self.iterations}  primal {lv.residual_at(t_done - 1):.3g}  {self.clocks()}", flush=True)

    def render(self):
        from rich.table import Table

        lv = self.live
        if self.receding:
            head, left = self.head(), self.left()
        else:
            t_done = lv.iteration_done()
            head, left = f"iteration {t_done}/{self.iterations}  primal {lv.residual_at(t_done - 1):.3g}", ""
        tab = Table(title=f"swarm up  run={self.run}  {self.title}  {head}  {self.clocks()}" + (f"  {left}" if left else ""))
        for col in ("agent", "pid", "state", "it", "primal", "dual", "stale mean", "solve ms", "late", "sent"):
            tab.add_column(col, justify="right")
        pids = self.pids()
        for i in range(lv.n):
            m = lv.metrics.get(i, {})
            last = m[max(m)] if m else None
            st = stale_values(m.values())
            pid = pids.get(f"agent-{i}")
            tab.add_row(
                str(i),
                str(pid) if pid else "remote",
                (NodeState.RUNNING if m and lv.status.get(str(i)) == NodeState.READY else lv.status.get(str(i), "?")),
                str(last.t) if last else "-",
                f"{last.primal:.3g}" if last else "-",
                f"{last.dual:.3g}" if last else "-",
                f"{np.mean(st):.2f}" if st else "-",
                f"{sum(last.solve_ms):.0f}" if last else "-",
                str(sum(int(p.late) for p in m.values())),
                str(last.sent) if last else "-",
            )
        ps = lv.proxy_stats
        caption = [f"proxy: forwarded {ps.get('forwarded', 0)}  delayed {ps.get('delayed', 0)}  dropped {ps.get('dropped', 0)}   decisions {lv.decisions}"]
        tab.caption = "\n".join(caption + [f"[yellow]{w}[/yellow]" for w in self.behind()])
        return tab
