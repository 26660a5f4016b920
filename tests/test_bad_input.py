"""Bad input over every verb: one line on stderr naming the problem, exit 2, nothing half-written.

The cases run `navmem.cli.main.main` in this process (fast): bad flags and bad episode files. Every
case checks that `--out` holds nothing that was left unfinished: no temporary file, no torn results
line. Failures while working (a full disk, Ctrl-C, a closed pipe) are `test_work_failures.py`'s.
"""

from __future__ import annotations

import gzip
import json
from pathlib import Path

import pytest
from bad_input_helpers import assert_nothing_half_written, assert_one_line, paths, run_main  # noqa: F401 (fixture)

from navmem.cli.main import main

VALID_EPISODE = {
    "episode_id": "e0",
    "scene_id": "house_00009",
    "start_position": [1.0, 0.0, 2.0],
    "start_rotation": [0.0, 0.0, 0.0, 1.0],
    "goals": [{"position": [3.0, 0.0, 2.0], "radius": 3.0, "instruction": "go", "geodesic_distance": 2.0}],
    "instruction": "go",
    "geodesic_distance": 2.0,
    "info": {},
}


def _episode_text(change: str) -> bytes:
    """An episodes file whose one episode has the bad value `change` names (raw JSON where needed)."""
    ep = json.loads(json.dumps(VALID_EPISODE))
    raw = None
    if change == "nan-position":
        ep["start_position"][0] = float("nan")  # json.dumps writes the non-JSON token NaN
    elif change == "inf-goal":
        raw = json.dumps({"episodes": [ep]}).replace("[3.0, 0.0, 2.0]", "[1e999, 0.0, 2.0]")
    elif change == "huge-position":
        ep["start_position"][2] = 1e300
    elif change == "string-coordinate":
        ep["start_position"][1] = "0"
    elif change == "zero-radius":
        ep["goals"][0]["radius"] = 0
    elif change == "negative-radius":
        ep["goals"][0]["radius"] = -1.5
    elif change == "infinite-geodesic":
        raw = json.dumps({"episodes": [ep]}).replace('"geodesic_distance": 2.0}', '"geodesic_distance": Infinity}')
    elif change == "negative-geodesic":
        ep["geodesic_distance"] = -3.0
    elif change == "zero-quaternion":
        ep["start_rotation"] = [0, 0, 0, 0]
    elif change == "nan-rotation":
        ep["start_rotation"][3] = float("nan")
    elif change == "fractional-object-id":
        ep["goals"][0]["object_id"] = 1.5
    elif change == "deep-info":
        deep: dict = {}
        node = deep
        for _ in range(30):
            node["x"] = {}
            node = node["x"]
        ep["info"] = deep
    elif change == "deep-json":
        raw = "[" * 100_000 + "]" * 100_000
    elif change == "huge-integer":
        raw = json.dumps({"episodes": [ep]}).replace('"radius": 3.0', '"radius": ' + "9" * 5000)
    elif change == "no-goals":
        ep["goals"] = []
    elif change == "goals-not-a-list":
        ep["goals"] = {"position": [0, 0, 0]}
    text = raw if raw is not None else json.dumps({"episodes": [ep]})
    return gzip.compress(text.encode(), mtime=0)


EPISODE_CASES = [
    ("nan-position", r"not valid JSON \(NaN is not a JSON number"),
    ("inf-goal", r"goals\[0\]\.position\[0\] must be finite"),
    ("huge-position", r"start_position\[2\] must be >= -100000 and <= 100000, got 1e\+300"),
    ("string-coordinate", r"start_position\[1\] must be a number, got str"),
    ("zero-radius", r"goals\[0\]\.radius must be > 0"),
    ("negative-radius", r"goals\[0\]\.radius must be > 0 and <= 1000, got -1\.5"),
    ("infinite-geodesic", r"Infinity is not a JSON number"),
    ("negative-geodesic", r"geodesic_distance must be >= 0"),
    ("zero-quaternion", r"start_rotation must be a unit quaternion"),
    ("nan-rotation", r"NaN is not a JSON number"),
    ("fractional-object-id", r"object_id must be an integer, got 1\.5"),
    ("deep-info", r"info is nested deeper than 16 levels"),
    ("deep-json", r"JSON nested 100000 levels deep, more than 64"),
    ("huge-integer", r"not valid JSON"),
    ("no-goals", r"episode has no goals"),
    ("goals-not-a-list", r"goals must be a list"),
]

# (id, argv with {out} {file} {eps} {vlnce} {long}, message regex); every one exits 2 and writes nothing.
CLI_CASES = [
    # house
    ("house-negative-seed", "house --seed -1 --out {out}", r"--seed: must be >= 0, got -1"),
    ("house-huge-seed", "house --seed 99999999999999999999 --out {out}", r"--seed: 1e\+20 is out of range"),
    ("house-seed-not-int", "house --seed abc --out {out}", r"argument --seed: invalid int value: 'abc'"),
    ("house-nan-scale", "house --seed 1 --px-per-m nan --out {out}", r"--px-per-m: expected a finite number"),
    ("house-inf-scale", "house --seed 1 --px-per-m inf --out {out}", r"--px-per-m: expected a finite number"),
    ("house-out-is-file", "house --seed 1 --out {file}", r"--out .*: exists and is not a directory"),
    ("house-out-under-proc", "house --seed 1 --out /proc/navmem-test", r"lies under /proc, a kernel file system"),
    ("house-out-name-too-long", "house --seed 1 --out {long}", r"name too long \(300 bytes in one part"),
    ("house-out-under-file", "house --seed 1 --out {file}/sub", r"is a file, not a directory"),
    ("house-missing-seed", "house --out {out}", r"the following arguments are required: --seed"),
    ("house-negative-views", "house --seed 1 --views -1 --out {out}", r"--views must be >= 0"),
    # episodes
    ("episodes-nan-distance", "episodes --houses 0:2 --min-distance nan --out {out}", r"--min-distance: expected a finite"),
    ("episodes-negative-seed", "episodes --houses 0:2 --seed -5 --out {out}", r"--seed: must be >= 0, got -5"),
    ("episodes-out-is-file", "episodes --houses 0:2 --out {file}", r"exists and is not a directory"),
    ("episodes-float-count", "episodes --houses 0:2 --per-house 1e3 --out {out}", r"invalid int value: '1e3'"),
    ("episodes-bad-range", "episodes --houses abc --out {out}", r"--houses 'abc': expected A:B"),
    ("episodes-unknown-task", "episodes --task objnav --houses 0:2 --out {out}", r"--task 'objnav': no such task"),
    ("episodes-no-subtasks", "episodes --task lifelong --subtasks 0:3 --houses 0:2 --out {out}", r"--subtasks '0:3'"),
    ("episodes-subtasks-reversed", "episodes --task lifelong --subtasks 9:5 --houses 0:2 --out {out}", r"1 <= MIN <= MAX"),
    ("episodes-subtasks-huge", "episodes --task lifelong --subtasks 5:500 --houses 0:2 --out {out}", r"MAX <= 50"),
    ("episodes-revisit-share", "episodes --task lifelong --revisit-share 1.5 --houses 0:2 --out {out}", r"--revisit-share must lie in \[0, 1\]"),
    ("train-astra-frame-off-patch", "train astra-cpu --out {out} --set policy.frame_height=401",
     r"does not fit the backbone's 16-pixel patch"),
    ("eval-zero-subgoal-steps", "eval --agent random --episodes {eps} --out {out} --max-steps-per-subgoal 0",
     r"--max-steps-per-subgoal: must lie in 1\.\.100000"),
    ("episodes-segments-objectnav", "episodes --task objectnav --segments 2 --houses 0:2 --out {out}", r"--segments is a moveto setting"),
    ("episodes-dev", "episodes --houses 0:2 --out /dev/shm/../null-navmem", r"lies under /dev"),
    # eval
    ("eval-zero-steps", "eval --agent random --episodes {eps} --out {out} --max-steps 0", r"--max-steps: must lie in 1\.\.100000"),
    ("eval-nan-steps", "eval --agent random --episodes {eps} --out {out} --max-steps nan", r"expected an integer, got 'nan'"),
    ("eval-zero-workers", "eval --agent random --episodes {eps} --out {out} --workers 0", r"--workers: must lie in 1\.\.256"),
    ("eval-huge-size", "eval --agent random --episodes {eps} --out {out} --size 100000", r"--size: must lie in 16\.\.2048"),
    ("eval-negative-seed", "eval --agent random --episodes {eps} --out {out} --seed -1", r"--seed: must lie in 0\.\."),
    ("eval-set-no-equals", "eval --agent random --episodes {eps} --out {out} --set p_stop", r"expected key=value, got 'p_stop'"),
    ("eval-set-twice", "eval --agent random --episodes {eps} --out {out} --set p_stop=0.1 --set p_stop=0.2", r"--set p_stop: given twice"),
    ("eval-unknown-agent", "eval --agent greedy --episodes {eps} --out {out}", r"unknown agent 'greedy'"),
    ("eval-baseline-checkpoint", "eval --agent random --checkpoint {file} --episodes {eps} --out {out}", r"agent 'random' takes no checkpoint"),
    ("eval-missing-checkpoint", "eval --agent vlm --checkpoint {out}-ckpt --episodes {eps} --out {out}", r"--checkpoint .*-ckpt: no such file"),
    ("eval-unknown-option", "eval --agent frontier --set speed=2 --episodes {eps} --out {out}", r"agent 'frontier': --set speed=2: unknown key \(valid keys: "),
    ("eval-nan-option", "eval --agent random --set p_stop=nan --episodes {eps} --out {out}", r"--set p_stop=nan: expected a finite number, got 'nan'"),
    ("eval-missing-episodes", "eval --agent random --episodes {out}-none.json.gz --out {out}", r"episodes file not found"),
    ("eval-out-is-file", "eval --agent random --episodes {eps} --out {file}", r"exists and is not a directory"),
    ("eval-out-proc", "eval --agent random --episodes {eps} --out /proc/self/navmem", r"lies under /proc"),
    ("eval-out-too-long", "eval --agent random --episodes {eps} --out {long}", r"name too long"),
    # generate
    ("generate-out-is-file", "generate vlmb --houses 0:2 --out {file}", r"exists and is not a directory"),
    ("generate-negative-seed", "generate vlmb --houses 0:2 --seed -1 --out {out}", r"--seed: must be >= 0"),
    ("generate-zero-workers", "generate vlmb --houses 0:2 --workers 0 --out {out}", r"--workers must be >= 1"),
    ("generate-unknown-pipeline", "generate bogus --houses 0:2 --out {out}", r"invalid choice: 'bogus'"),
    ("generate-empty-range", "generate vlmb --houses 3:3 --out {out}", r"selects no house"),
    ("generate-nan-option", "generate vlmb --houses 0:2 --min-target-fraction nan --out {out}",
     r"--min-target-fraction: expected a finite number"),
    ("generate-inf-option", "generate vlmb --houses 0:2 --chat-timeout-s=-inf --out {out}",
     r"--chat-timeout-s: expected a finite number"),
    ("generate-vision-bad-size", "generate vision --houses 0:2 --sizes 48,400x --out {out}", r"sizes '48,400x': '400x' is not a size"),
    ("generate-vision-tiny-size", "generate vision --houses 0:2 --sizes 4 --out {out}", r"size 4x4: each side must lie in 8\.\.2048"),
    ("generate-vision-zero-views", "generate vision --houses 0:2 --views-per-house 0 --out {out}",
     r"--views-per-house: expected an integer in \[1, 100000\], got '0'"),
    ("generate-vision-bad-split", "generate vision --houses 0:2 --split test --out {out}", r"split 'test': choose one of"),
    # demo
    ("demo-out-is-file", "demo --out {file}", r"--out .*: exists and is not a directory"),
    ("demo-negative-seed", "demo --seed -2 --out {out}", r"--seed: must be >= 0, got -2"),
    ("demo-huge-houses", "demo --houses 100000000000000000000 --out {out}", r"--houses: 1e\+20 is out of range"),
    # primitives
    ("primitives-zero-limit", "primitives {vlnce} --limit 0", r"--limit: must lie in 1\.\."),
    ("primitives-nan-timeout", "primitives {vlnce} --chat-timeout nan", r"--chat-timeout: expected a finite number"),
    ("primitives-missing", "primitives {out}-none.json.gz", r"no such file"),
    ("primitives-nan-file", "primitives {vlnce_nan}", r"not a VLN-CE json.gz file \(not valid JSON \(NaN"),
    ("primitives-deep-file", "primitives {vlnce_deep}", r"JSON nested 5000 levels deep"),
    ("primitives-long-instruction", "primitives {vlnce_long}", r"instruction_text has 30000 characters, more than 20000"),
    # bench
    ("bench-zero-steps", "bench sim --steps 0", r"--steps must lie in 1\.\.1e\+06, got 0"),
    ("bench-huge-resolution", "bench sim --resolutions 1000000", r"--resolutions '1000000': each size must lie in 16\.\.2048"),
    ("bench-bad-resolutions", "bench sim --resolutions a,b", r"expected comma-separated integers"),
    ("bench-negative-repeats", "bench sim --repeats -1", r"--repeats must lie in 1\.\.1000, got -1"),
    ("bench-zero-frames", "bench memory --frames 0 10", r"--frames must lie in 1\.\.100000, got 0"),
    ("bench-bad-device", "bench memory --device gpu7", r"--device 'gpu7': expected auto, cpu"),
    ("bench-nan-budget", "bench memory --max-mem-mb nan", r"--max-mem-mb: expected a finite number"),
    ("bench-no-benchmark", "bench", r"the following arguments are required: <benchmark>"),
    # the entry point
    ("unknown-verb", "teleport --now", r"invalid choice: 'teleport'"),
    ("eval-no-arguments", "eval", r"the following arguments are required: --agent, --episodes, --out"),
]


@pytest.mark.parametrize("argv, pattern", [c[1:] for c in CLI_CASES], ids=[c[0] for c in CLI_CASES])
def test_bad_flags(paths, capsys, argv, pattern):
    args = [a.format(**paths) for a in argv.split()]
    try:
        code = main(args)
    except SystemExit as exc:  # argparse refusals exit from inside parse_args
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2
    assert_one_line(err, pattern)
    assert not Path(paths["out"]).exists()
    assert Path(paths["file"]).read_text() == "keep me\n"
    assert_nothing_half_written(Path(paths["root"]))


@pytest.mark.parametrize("change, pattern", EPISODE_CASES, ids=[c[0] for c in EPISODE_CASES])
def test_bad_episode_files(tmp_path, capsys, change, pattern):
    bad = tmp_path / "bad.json.gz"
    bad.write_bytes(_episode_text(change))
    out = tmp_path / "out"
    code, err = run_main(["eval", "--agent", "random", "--episodes", str(bad), "--out", str(out)], capsys)
    assert code == 2
    assert_one_line(err, pattern)
    assert not out.exists()
