"""Shared fixtures of the test suite."""

from __future__ import annotations

import pytest
import torch as th


@pytest.fixture(autouse=True)
def one_torch_thread():
    """Small networks train faster on one thread, and do not fight other tests for the cores."""
    threads = th.get_num_threads()
    th.set_num_threads(1)
    yield
    th.set_num_threads(threads)
