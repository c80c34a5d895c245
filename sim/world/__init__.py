"""The world process (`python -m sim world`): the bus's zenoh router, the lockstep clock
(`clock`, a pure state machine) and the people walking in the scenario (`process`)."""
