"""One run, two schedules: the spec, the builders, the in-process runner, metrics and outputs."""
