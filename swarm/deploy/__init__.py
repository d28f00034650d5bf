"""`swarm up`: the supervisor of a deployed run, in parts (process tree, roster and agent-loss
policy, typed events, live state, progress view, outputs), composed by `supervisor.Supervisor`."""

from swarm.deploy.config import (
    DEFAULT_MPC_PERIOD_MS,
    DEFAULT_PERIOD_MS,
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_PLAN_FAILED,
    EXIT_TREE_FAILED,
    UpConfig,
    UpResult,
)
from swarm.deploy.supervisor import Supervisor, run_up

__all__ = ["DEFAULT_MPC_PERIOD_MS", "DEFAULT_PERIOD_MS", "EXIT_INTERRUPTED", "EXIT_OK", "EXIT_PLAN_FAILED", "EXIT_TREE_FAILED", "Supervisor", "UpConfig", "UpResult", "run_up"]
