"""A whole `swarm up` tree killed with SIGKILL (supervisor, recorder and all) leaves a run.mcap
that `swarm recover` turns into a finished recording with every completed chunk's messages."""

from __future__ import annotations

import os
import signal

from swarm.cli import main as cli_main
from swarm.core.wire import decode
from swarm.recorder import iter_recording
from swarm.recorder.reader import summary_counts
from swarm.recorder.seqs import seq_report
from tests.integration.test_recorder_process import complete_chunk_messages
from tests.integration.util import Proc, free_port, parse_pids, pid_alive, wait_for


def test_sigkilled_tree_leaves_a_recoverable_mcap(tmp_path, capsys):
    run = "treekill"
    out = tmp_path / run
    p = Proc(["-m", "swarm.cli", "up", "--listen", f"tcp/127.0.0.1:{free_port()}", "--run", run, "--out", str(out), "--agents", "3", "--iterations", "200", "--horizon", "12", "--period-ms", "300"])
    mcap = out / "run.mcap"
    pids: dict[str, int] = {}
    try:
        pids = parse_pids(p.wait_line("pids:", 60))
        p.wait_line("iteration 2/", 60)
        # a chunk holding agent metrics is on disk (the recorder closes one every second)
        wait_for(lambda: any(b"metrics" in d for d in complete_chunk_messages(mcap)[0]), 30, "a completed chunk with metrics")
        for pid in [p.p.pid, *pids.values()]:
            os.kill(pid, signal.SIGKILL)
        p.wait(10)
        wait_for(lambda: not any(pid_alive(v) for v in pids.values()), 10, "every process gone")
    finally:
        p.kill_tree(list(pids.values()))
    assert summary_counts(mcap) is None  # the recorder never finished the file
    assert cli_main(["recover", str(mcap), "-o", str(tmp_path / "fixed.mcap")]) == 0
    assert capsys.readouterr().out.startswith("recovered ")
    fixed = tmp_path / "fixed.mcap"
    kinds = [decode(m.data, run=run, key=m.topic).kind for m in iter_recording(fixed) if m.fmt == "envelope"]
    kept, _ = complete_chunk_messages(mcap)
    assert len(kinds) + sum(1 for m in iter_recording(fixed) if m.fmt != "envelope") >= len(kept) > 0
    assert "control" in kinds and "metrics" in kinds and "copy" in kinds
    # the recovered recording's seq tally: nothing missing inside what the kill left
    rep = seq_report(fixed, run)
    assert rep["missing"] == 0 and {"0", "1", "2", "up"} <= set(rep["per_source"]), rep
    assert cli_main(["inspect", str(fixed)]) == 0
