"""What every sim process on the bus shares: `session` (zenoh sessions, stop signals,
endpoint checks) and `verdicts` (the signing verdicts of bus samples, as recorded)."""
