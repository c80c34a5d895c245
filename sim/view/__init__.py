"""The fleet in rerun: `pipeline` (bus samples -> one rerun recording, the static scene and
the blueprint; used live and in replay) and `live` (the live view process, `python -m sim
view`, attached to a running bus)."""
