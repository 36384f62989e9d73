"""Helper threads run at the lowest priority; the thread that starts them keeps its own."""

from __future__ import annotations

import os
import sys
import threading
from concurrent.futures import ThreadPoolExecutor

import pytest

from coperception_uavs.core import threads

pytestmark = pytest.mark.skipif(
    not sys.platform.startswith("linux"), reason="per-thread nice values are Linux's"
)


def _nice() -> int:
    return os.getpriority(os.PRIO_PROCESS, threading.get_native_id())


def test_lower_priority_lowers_only_the_calling_thread() -> None:
    before = _nice()
    assert before < threads.HELPER_NICE  # else the test could not fail
    with ThreadPoolExecutor(1, initializer=threads.lower_priority) as pool:
        assert pool.submit(_nice).result() == threads.HELPER_NICE
    with ThreadPoolExecutor(1) as pool:
        assert pool.submit(_nice).result() == before  # a new thread inherits the creator's
    assert _nice() == before
