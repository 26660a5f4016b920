"""`navmem calibrate stop|target CHECKPOINT DATA [--json PATH]`: a trained policy's decision threshold.

- `stop` (hiermem): P(stop) against the follower's STOP labels on held-out samples of houses outside
  `--exclude-houses` (the evaluation's: the move-to A.1 set is 0:100); the threshold of the best F1.
  Use it as `navmem eval --agent hiermem --set stop_threshold=T`.
- `target` (astra): the answers teacher-forced on `--split` (per kind: right kind, coordinate
  error), then P(target kind) against the labels; the threshold of the best F0.5. Use it as
  `navmem eval --agent astra --set target_threshold=T`. Pick it on held-out houses.

DATA is what the run trained on (RUN/data, or its --data directory). The result is printed (a
table, then a JSON object as the last line) and written as JSON to `--json`, by default
RUN/calibration_<what>.json beside RUN/checkpoints/.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from navmem.cli.argtypes import int_in
from navmem.errors import NavmemError

HELP = "calibrate a trained policy's threshold (hiermem stop, astra target) on held-out samples; writes JSON"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """What to calibrate, the checkpoint, its data, and where the result goes."""
    sub = parser.add_subparsers(dest="what", metavar="<what>", required=True)
    stop = sub.add_parser("stop", help="the hiermem agent's stop_threshold (best F1 of P(stop) >= T)")
    target = sub.add_parser("target", help="the astra agent's target_threshold (best F0.5 of P(target) >= T)")
    for p in (stop, target):
        p.add_argument("checkpoint", help="a navmem train run, or its checkpoint (RUN/checkpoints/<step> or latest)")
        p.add_argument("data", help="the dataset the run trained on (RUN/data, or its --data directory)")
        p.add_argument("--json", dest="json_path", default=None,
                       help="where to write the result (default: RUN/calibration_<what>.json)")
    stop.add_argument("--exclude-houses", default="0:100", help="house seeds A:B left out (the evaluation's)")
    stop.add_argument("--chunks", type=int_in(1, 1_000_000), default=200,
                      help="held-out chunks read, spread over the split")
    stop.add_argument("--sample", action="store_true",
                      help="record that the agent draws its moves from the policy (else the likeliest move)")
    target.add_argument("--split", choices=("train", "val"), default="val")
    target.add_argument("--chunks", type=int_in(1, 1_000_000), default=60, help="chunks read at most")
    target.add_argument("--stride", type=int_in(1, 1_000_000), default=1, help="read every K-th chunk")


def result_path(checkpoint: Path, what: str) -> Path:
    """RUN/calibration_<what>.json for a checkpoint RUN/checkpoints/<step> (or latest) or RUN itself;
    refused for a saved policy outside a run."""
    from navmem.train.calibrate import calibration_path

    if (checkpoint / "checkpoints").is_dir():
        return calibration_path(checkpoint, what)
    if checkpoint.parent.name != "checkpoints":
        raise NavmemError(f"{checkpoint}: not a run or a checkpoint in its checkpoints/ directory; give --json PATH")
    return calibration_path(checkpoint.parent.parent, what)


def run(args: argparse.Namespace) -> int:
    """Calibrate, print, write the JSON result."""
    from navmem.train.calibrate import calibrate_stop, calibrate_target, write_calibration

    checkpoint = Path(args.checkpoint)
    for name, path in (("checkpoint", checkpoint), ("data", Path(args.data))):
        if not path.is_dir():
            raise NavmemError(f"{name} {path}: no such directory")
    out = Path(args.json_path) if args.json_path else result_path(Path(os.path.abspath(checkpoint)), args.what)
    import torch

    if args.what == "stop":
        torch.set_num_threads(1)  # small batches of a small model: more threads only contend
        calibration = calibrate_stop(checkpoint, args.data, args.exclude_houses, args.chunks)
    else:
        calibration = calibrate_target(checkpoint, args.data, args.split, args.chunks, args.stride)
    write_calibration(out, args.what, checkpoint, calibration, sample=getattr(args, "sample", False))
    print("\n".join(calibration.lines))
    return 0
