"""Fixtures shared by end-to-end test modules (pytest finds them here; never import them)."""

from __future__ import annotations

import subprocess
from collections.abc import Iterator

import pytest

from tests.e2e.test_world_clock import TIMEOUT_S, Proc


@pytest.fixture
def procs() -> Iterator[list[Proc]]:
    """Processes started by a test: stopped with SIGTERM at the end, each must exit 0."""
    started: list[Proc] = []
    yield started
    problems = []
    for p in reversed(started):  # bridge and vehicles first, the world (router) last
        if p.popen.poll() is None:
            p.popen.terminate()
            try:
                rc = p.popen.wait(timeout=TIMEOUT_S)
            except subprocess.TimeoutExpired:
                p.popen.kill()
                p.popen.wait(timeout=10)
                rc = None
            if rc != 0:
                problems.append((p.args, rc, p.stderr()))
        for stream in (p.popen.stdout, p.popen.stderr):
            if stream is not None:
                stream.close()
    assert not problems, f"processes that did not stop cleanly: {problems}"
