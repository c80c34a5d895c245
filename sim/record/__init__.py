"""The flight record: one MCAP per run, and everything that reads it back.

`topics` (channel names, encodings and schemas), `mcap_io` (writer core and recovering
reader), `recorder` (the recorder process, `python -m sim record`), `replay` (`python -m sim
replay`: a record into rerun, or a tlog), `onboard` (the vehicles' onboard logs in a replay).
"""
