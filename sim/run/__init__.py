"""A whole run (`python -m sim run`): run folder files, metrics, launcher, in-process run.

`files` (the fleet file the hosts read), `metrics` (summary.json and the safety figures
behind it), `telemetry` (what the launcher learns from the bus alone), `launcher` (every
process on the bus, supervised), `inprocess` (the same flight in one process, no bus).
"""
