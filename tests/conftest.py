"""Shared fixtures: an isolated reference cache per test session."""

import pytest


@pytest.fixture(autouse=True)
def _isolated_cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("PDFE_CACHE", str(tmp_path_factory.getbasetemp() / "pdfe-cache"))
