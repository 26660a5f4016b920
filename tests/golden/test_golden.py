"""Behaviour is unchanged by reorganising the code: the same commands write the same bytes.

`digest.json` was captured by `capture.py` from the code as it stood before the reorganisation
into its current layout; every later change must reproduce it (a deliberate change of behaviour
recaptures it in the same commit, saying why).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from capture import run_all

HERE = Path(__file__).parent


def test_commands_write_what_they_wrote_before(tmp_path, monkeypatch):
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    # the toy training's floats depend on torch's thread count: pin the one the digest was captured with
    # (2, the cores of the machines it runs on), whatever the caller's OMP_NUM_THREADS says
    monkeypatch.setenv("OMP_NUM_THREADS", "2")
    navmem = str(Path(sys.executable).with_name("navmem"))
    expected = json.loads((HERE / "digest.json").read_text())
    got = run_all(tmp_path, navmem)
    changed = sorted(k for k in expected.keys() | got.keys() if expected.get(k) != got.get(k))
    assert not changed, f"outputs changed: {changed}"
