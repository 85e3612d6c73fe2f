"""The thread budget: one share of the cores per process, applied to torch and OpenCV, handed to
the processes it starts, and restored after a scoped change."""

import os
import subprocess
import sys

import pytest

from challencap_blender.core.util.threads import (
    BUDGET_ENV,
    children_budget,
    scoped_budget,
    set_thread_budget,
    share,
    thread_budget,
)


def test_a_share_splits_the_cores_between_the_processes_and_never_falls_to_zero():
    assert share(2, cores=2) == 1 and share(1, cores=2) == 2 and share(4, cores=16) == 4
    assert share(3, cores=2) == 1 and share(0, cores=8) == 8
    with scoped_budget(6):
        assert share(2) == 3  # a worker's workers split its own share


def test_the_budget_resizes_torch_and_opencv_and_a_scope_puts_them_back():
    import cv2
    import torch

    before_torch, before_budget = torch.get_num_threads(), thread_budget()
    with scoped_budget(1) as budget:
        assert budget == 1 and thread_budget() == 1
        assert torch.get_num_threads() == 1 and cv2.getNumThreads() == 1
        assert os.environ[BUDGET_ENV] == "1" and os.environ["OPENBLAS_NUM_THREADS"] == "1"
    assert thread_budget() == before_budget and torch.get_num_threads() == before_torch
    with pytest.raises(ValueError, match="at least 1"):
        set_thread_budget(-2)


def test_a_child_started_inside_children_budget_begins_on_it():
    code = "from challencap_blender.core.util.threads import thread_budget; print(thread_budget())"
    before = os.environ.get(BUDGET_ENV)
    with children_budget(3):
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "3" and os.environ.get(BUDGET_ENV) == before


def test_the_networks_run_on_the_budget_whatever_torch_was_set_to():
    import numpy as np
    import torch

    from challencap_blender.core.detect.blazepose.models import run_network

    counts = []

    def network(x):
        counts.append(torch.get_num_threads())
        return [x.sum(dim=(1, 2, 3))]

    with scoped_budget(1):
        torch.set_num_threads(3)  # other code (training) resized torch's pool meanwhile
        (out,) = run_network(network, [np.ones((4, 4, 3), np.float32)], "cpu")
        assert counts == [1] and out.tolist() == [48.0] and torch.get_num_threads() == 3
