"""Fixtures of the training tests: one small vlmb dataset per session, one intra-op thread."""

from __future__ import annotations

from pathlib import Path

import pytest
from train_helpers import HOUSES


@pytest.fixture(scope="session")
def action_data(tmp_path_factory) -> Path:
    """A finished vlmb dataset (action samples of train and val_unseen houses) at small renders."""
    from navmem.train.recipes.toy_cpu import ToyDataConfig, generated_dataset

    root = tmp_path_factory.mktemp("train-data") / "vlmb"
    return generated_dataset(ToyDataConfig(houses=HOUSES, episodes_per_house=3, render_size=32), root)


@pytest.fixture(autouse=True)
def one_thread():
    """One intra-op thread: on two shared cores a second thread makes these tiny models ~10x slower."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
