"""Strict, reproducible settings for every test: float64, no silent rank promotion, and a data
cache of the session's own (never the user's ``~/.cache``)."""

import os
from pathlib import Path

import jax
import pytest

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_rank_promotion", "raise")


def _feeders_folder() -> Path | None:
    value = os.environ.get("JAXVVO_FEEDERS", "").strip()
    return Path(value) if value and Path(value).is_dir() else None


@pytest.fixture(scope="session", autouse=True)
def _session_cache(tmp_path_factory):
    """``JAXVVO_CACHE`` in a temporary folder for the whole session (subprocesses inherit it):
    the tests fill and read their own EnbPI cache and leave the user's alone."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("JAXVVO_CACHE", str(tmp_path_factory.mktemp("jaxvvo-cache")))
        yield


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
    (its EnbPI fits land in the session's cache, where other tests find them)."""
    from jaxvvo.data import build_case_series

    return build_case_series("builtin:ieee13")
