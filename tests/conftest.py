"""Shared test settings: hypothesis profiles and one torch thread per test."""

import os

import pytest
import torch
from hypothesis import settings

# CI replays the same examples on every run (a red build is reproducible); locally every run draws
# fresh examples, so repeated runs keep exploring. Select one explicitly with --hypothesis-profile.
settings.register_profile("ci", derandomize=True, print_blob=True, deadline=None)
settings.register_profile("dev", deadline=None)
settings.load_profile("ci" if os.environ.get("CI") == "true" else "dev")


@pytest.fixture(autouse=True, scope="session")
def _sb3_logs_in_basetemp(tmp_path_factory):
    """SB3's ``learn`` without a custom logger makes an empty ``SB3-<date>`` folder in the system's temp
    directory at every call: a few hundred per suite run, never removed. Point it into pytest's own
    temporary tree, which pytest prunes."""
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("SB3_LOGDIR", str(tmp_path_factory.mktemp("sb3_logs")))
        yield


@pytest.fixture(autouse=True)
def _one_torch_thread():
    """Tests use tiny networks and tensors: one intra-op thread is much faster for them, and immune
    to CPU oversubscription on a busy machine. The previous setting is restored after each test."""
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)
