"""Shared set-up of every test: torch on one thread, in this process and in the processes tests start.

torch's default is a thread per core. On the 2-core development machine, shared with other jobs, that
made the tests that fit or evaluate a network several times slower, up to ten (the OpenMP threads wait
on each other when the cores are busy), and which tests ran so depended on the order they ran in: a
test that set two threads left them to the tests after it (issue 54). No test's result depends on the
thread count (the ROS node and the labelling workers pin their own); a test that wants another sets it,
and this fixture puts one thread back after it. ``OMP_NUM_THREADS`` is set before torch is imported, so
the ``python -m marineformer`` processes the tests start inherit it (a variable already set is kept).
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import pytest  # noqa: E402
import torch  # noqa: E402


@pytest.fixture(autouse=True)
def _one_torch_thread() -> None:
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(1)
