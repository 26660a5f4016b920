"""The policy factory and the shared answer format stay lazy: naming a family imports no model code."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from navmem.errors import NavmemError
from navmem.policies import factory

SRC = Path(__file__).resolve().parents[2] / "src"


def test_importing_the_factory_and_coordinates_loads_no_torch():
    code = (
        "import sys; import navmem.policies.factory, navmem.policies.coordinates, navmem.policies.astra; "
        "print(sorted(m for m in ('torch', 'transformers', 'navmem.policies.astra.modeling') if m in sys.modules))"
    )
    env = dict(os.environ, PYTHONPATH=str(SRC))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    assert out.stdout.strip() == "[]"


def test_names_are_checked_and_listed():
    assert factory.POLICY_NAMES == ("astra", "hiermem")
    assert factory.known_policy_name("astra") == "astra"
    with pytest.raises(NavmemError, match="unknown policy 'qwen'; choose one of: astra, hiermem"):
        factory.known_policy_name("qwen")
    with pytest.raises(NavmemError, match="unknown policy 3"):
        factory.checkpoint_module(3)  # type: ignore[arg-type]


def test_a_policy_object_names_its_family():
    class FromAttribute:
        policy_name = "hiermem"

    assert factory.policy_name_of(FromAttribute()) == "hiermem"
    with pytest.raises(NavmemError, match="not a policy of a known family"):
        factory.policy_name_of(object())
