"""Readiness of a TCP listener on loopback, for tests and campaign scripts.

A run's zenoh router is a port before it is a process anyone can ask, so its readiness is
polled by connecting; everything after it is awaited by heartbeat.
"""

from __future__ import annotations

import socket
import time


def tcp_port_accepts(port: int, timeout_s: float) -> bool:
    """True once 127.0.0.1:port accepts a TCP connection, False after timeout_s seconds."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=1.0):
                return True
        except OSError:
            if time.monotonic() > deadline:
                return False
            time.sleep(0.1)  # polling a port for readiness (no process to ask yet)
