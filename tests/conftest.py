"""Strict, reproducible settings for every test: float64, no silent rank promotion."""

import os
from pathlib import Path

import jax
import pytest

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_rank_promotion", "raise")


def _feeders_folder() -> Path | None:
    value = os.environ.get("JAXVVO_FEEDERS", "").strip()
    return Path(value) if value and Path(value).is_dir() else None


@pytest.fixture(scope="session")
def feeders() -> Path:
    """The official OpenDSS test feeders (JAXVVO_FEEDERS); skips when they are not there."""
    folder = _feeders_folder()
    if folder is None:
        pytest.skip("JAXVVO_FEEDERS does not name a folder of the official OpenDSS feeders")
    return folder


@pytest.fixture(scope="session")
def ieee13_series():
    """The built-in 13-node case's CaseSeries (SimBench profiles, EnbPI), built once per session
    (jaxvvo.data caches the EnbPI fits on disk, so later sessions are fast too)."""
    from jaxvvo.data import build_case_series

    return build_case_series("builtin:ieee13")
