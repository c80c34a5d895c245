"""Vehicle flight software: dynamics, control, autopilot and MAVLink endpoint (issue 3)."""
