"""The MCAP recorder (docs/architecture.md §6): every message of a run, one channel per key expression.

`McapRecorder` is the transport-free writer; `swarm.recorder.node` is the process that
feeds it from Zenoh; `swarm.recorder.reader` reads a recording back (also a truncated one).
"""

from swarm.recorder.reader import RecordedMessage, channel_counts, iter_recording
from swarm.recorder.writer import CHUNK_SIZE, McapRecorder

__all__ = ["CHUNK_SIZE", "McapRecorder", "RecordedMessage", "channel_counts", "iter_recording"]
