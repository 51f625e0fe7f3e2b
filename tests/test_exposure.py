"""`cosim serve --bind`: ports reachable from elsewhere with no signing get a warning."""

from __future__ import annotations

import pytest

from cosim.live.served import exposure_warning


@pytest.mark.parametrize("bind", ["127.0.0.1", "127.0.0.2", "::1", "localhost"])
def test_loopback_gets_no_warning(bind):
    assert exposure_warning(bind, None) is None


@pytest.mark.parametrize("bind", ["0.0.0.0", "192.168.1.20", "::", "drone-lab.local"])
def test_anything_else_unsigned_is_warned_about(bind):
    text = exposure_warning(bind, None)
    assert text is not None and f"--bind {bind}" in text and "--signing-key" in text
    assert "anyone who can reach" in text


def test_signing_silences_it():
    assert exposure_warning("0.0.0.0", b"k" * 32) is None
