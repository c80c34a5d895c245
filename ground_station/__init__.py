"""Ground station: plans the deformation of the leading triangle (A*) and drives the fleet.

Pure cores (no I/O): `scenario` (validated model), `deformation` (continuum-deformation math),
`geometry` (no-fly-zone clearance), `presence` (human-presence field), `planner` (A*),
`trajectory` (time law and sampling). Thin shells: `plan_io`, `figures`, `cli`.
"""

from ground_station import _jit  # noqa: F401  (sets the compiled-kernel cache before use)
