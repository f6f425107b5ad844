"""The malloc thresholds of :mod:`dolfinx_meshfree.heap` (set when the package is imported)."""

from __future__ import annotations

import platform

import pytest

import dolfinx_meshfree  # noqa: F401  (sets up the dolfinx wheel before dolfinx is imported)
from dolfinx_meshfree.heap import retain_freed_memory

GLIBC = platform.system() == "Linux" and platform.libc_ver()[0] == "glibc"


@pytest.mark.skipif(not GLIBC, reason="mallopt is glibc's")
def test_thresholds_are_set_on_glibc():
    """glibc's mallopt returns 1 when it accepts a value: both thresholds are accepted."""
    assert retain_freed_memory() is True


def test_environment_opts_out(monkeypatch):
    """DOLFINX_MESHFREE_MALLOC=default leaves malloc alone."""
    monkeypatch.setenv("DOLFINX_MESHFREE_MALLOC", "default")
    assert retain_freed_memory() is False
