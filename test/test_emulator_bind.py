"""The emulator warns loudly when it serves the rig beyond this machine."""

from __future__ import annotations

import pytest

from psr_ros.emulator import exposure_warning


@pytest.mark.parametrize('host', ['0.0.0.0', '::', '192.168.1.5', 'rig-bridge.lab'])
def test_a_reachable_bind_is_warned_about(host: str) -> None:
    warning = exposure_warning(host, 5760)
    assert warning.startswith('WARNING') and f'{host}:5760' in warning and '127.0.0.1' in warning


@pytest.mark.parametrize('host', ['127.0.0.1', '127.0.0.2', '::1', 'localhost'])
def test_loopback_binds_are_quiet(host: str) -> None:
    assert exposure_warning(host, 5760) == ''
