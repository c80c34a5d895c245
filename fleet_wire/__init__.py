"""The wire contract: the one package that the ground station and the vehicles both import.

It holds what both sides of a link must agree on and nothing else: MAVLink system ids and
dialect, zenoh key expressions, how mission items carry the plan, and frame conversions.
"""
