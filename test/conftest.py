"""Shared fixtures: ROS isolation for every test, a private ROS context per test."""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator

import pytest

# Discovery stays on this machine; tests never use domain 0.
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.setdefault('RCUTILS_COLORIZED_OUTPUT', '0')


@pytest.fixture
def ros_domain() -> Iterator[int]:
    """A domain id of this test's own; child processes get it through ROS_DOMAIN_ID."""
    from helpers.ros_harness import reserved_domain

    with reserved_domain() as domain:
        yield domain


@pytest.fixture
def ros(ros_domain: int) -> Iterator[object]:
    """A RosHarness: private context in a unique domain, an executor, a probe node."""
    from helpers.ros_harness import RosHarness

    harness = RosHarness(ros_domain)
    try:
        yield harness
    finally:
        harness.close()


@pytest.fixture
def psr(capsys: pytest.CaptureFixture[str]) -> Callable[..., tuple[int, str, str]]:
    """Run `psr ARGS...` in-process; returns (exit code, stdout, stderr)."""
    from psr_ros.cli import main as cli_main

    def run(*argv: object) -> tuple[int, str, str]:
        capsys.readouterr()
        try:
            code = cli_main.main([str(a) for a in argv])
        except SystemExit as stop:   # argparse rejects an argument
            code = int(stop.code or 0)
        out, err = capsys.readouterr()
        return code, out, err

    return run


@pytest.fixture
def ros_env(ros_domain: int) -> dict[str, str]:
    """Environment for child processes that must discover this test's nodes."""
    return {**os.environ, 'ROS_DOMAIN_ID': str(ros_domain)}


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Mark every test that runs a ROS graph `live`: those time their samples, so `make test`
    runs them alone, after the rest has run on all cores."""
    for item in items:
        if 'ros_domain' in getattr(item, 'fixturenames', ()):
            item.add_marker(pytest.mark.live)


def pytest_terminal_summary(terminalreporter) -> None:
    """Print the fault matrix's measured fault-to-disarm times, when its tests ran."""
    try:
        from helpers.link_proxy import FAULT_TIMINGS
    except ImportError:
        return
    if not FAULT_TIMINGS:
        return

    def cell(value: float | None) -> str:
        return '-' if value is None else f'{value * 1e3:6.0f} ms'

    terminalreporter.section('fault to disarmed rig (wall time)')
    terminalreporter.write_line(f'{"fault":46s} {"host":>9s} {"rig":>9s}')
    for fault, (host, rig) in FAULT_TIMINGS.items():
        terminalreporter.write_line(f'{fault:46s} {cell(host):>9s} {cell(rig):>9s}')
