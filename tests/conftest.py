"""Test-wide settings: the built-NLP disk cache goes to a folder of the test session's own,
so the suite never writes into (or reads a stale solver from) the user's ~/.cache."""

import os

import pytest


@pytest.fixture(autouse=True, scope="session")
def _private_nlp_cache(tmp_path_factory):
    old = os.environ.get("MCR_OPT_CACHE")
    os.environ["MCR_OPT_CACHE"] = str(tmp_path_factory.mktemp("nlp_cache"))
    yield
    if old is None:
        os.environ.pop("MCR_OPT_CACHE", None)
    else:
        os.environ["MCR_OPT_CACHE"] = old
