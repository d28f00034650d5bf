"""The save / compare step the golden scripts share (golden_trials.py, golden_mpc.py): a speed-up
must leave every output of a run as it was.

`check(mode, path, name, data, cpu)` saves `data` (arrays and scalars) to `path` or compares it
with what is there, prints one line, and returns the largest absolute difference (inf when a
shape changed). Not a command of its own.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def check(mode: str, path: Path, name: str, data: dict, cpu: float) -> float:
    if mode == "save":
        np.savez(path, **data)
        print(f"{name}: saved, cpu {cpu:.1f} s", flush=True)
        return 0.0
    ref = np.load(path)
    diffs = {}
    for k in data:
        x, y = np.asarray(data[k], float), ref[k].astype(float)
        diffs[k] = float("inf") if x.shape != y.shape else float(np.max(np.abs(x - y), initial=0.0))
    d = max(diffs.values())
    bad = {k: v for k, v in diffs.items() if v > 0}
    print(f"{name}: max diff {d:.3g} {bad if bad else '(bit-identical)'} cpu {cpu:.1f} s", flush=True)
    return d
