"""The training loop: one for every policy, on accelerate (one process, or `accelerate launch` over N).

`train(recipe, out)` runs a recipe into the run directory ``out`` and resumes it when ``out`` already
holds a checkpoint (the same call, or the same command, continues where a killed run stopped):

* AdamW over the policy's parameter groups; linear warm-up then cosine (`lr_factor`); gradient
  accumulation (DDP syncs only on the last micro-batch); gradient-norm clipping; bf16 autocast where
  the GPU has it (``train.precision=auto``); the policy's gradient checkpointing and peft LoRA on request.
* The data order is `navmem.train.batches`: fixed by (seed, epoch); each global batch is split
  across processes, so N processes at the same global batch follow one process's loss curve.
* Every `checkpoint_every` steps, at the end and when the time budget runs out: a checkpoint
  (`navmem.train.checkpoint`) with the weights, optimiser, schedule, every process's RNG states and
  the data position. With ``train.deterministic`` a killed-and-resumed run ends bit-equal to an
  uninterrupted one.
* A loss that is NaN or infinite stops the run before the optimiser step, so the last checkpoint
  (the last good state) is what `latest` keeps naming.
* Outputs (main process): RUN/run.json, RUN/metrics.jsonl, a tqdm bar with ETA, a held-out loss every
  `eval_every` steps, RUN/report.md with RUN/loss.png, RUN/eval.json from the recipe's evaluation,
  and what the recipe's export writes after each checkpoint.
"""

from __future__ import annotations

import contextlib
import math
import os
import sys
import time
import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from navmem.errors import NavmemError
from navmem.train import checkpoint as ckpt
from navmem.train.batches import Position, batch_stream, epoch_batches, fixed_batches
from navmem.train.config import TrainConfig, config_diff, config_hash, config_to_json, resolve_schedule, run_config
from navmem.policies.backbone_ref import resolve_backbone
from navmem.policies.lora import apply_lora
from navmem.policies.pretrained import TRAIN_CONFIG_FILE, save_pretrained
from navmem.train.policy import LossModule, check_policy, optimizer_groups
from navmem.train.recipe import DataBundle, EvalContext, Recipe
from navmem.train.report import MetricsLog, read_metrics, write_report

RUN_FILE = "run.json"
EVAL_FILE = "eval.json"


@dataclass
class TrainResult:
    """What a `train` call did."""

    run_dir: Path
    step: int  # optimiser steps done (in total, over every resumed part)
    resumed_from: int  # 0 for a fresh run
    stopped: str  # "finished", "time budget" or "already finished"
    loss: float | None  # the last step's training loss
    checkpoint: Path | None
    evaluation: dict | None


def lr_factor(step: int, config: TrainConfig) -> float:
    """The multiplier of every group's lr at optimiser step `step` (0-based): warm-up, then cosine."""
    if step < config.warmup_steps:
        return (step + 1) / config.warmup_steps
    span = max(1, config.steps - config.warmup_steps)
    progress = min(1.0, (step - config.warmup_steps) / span)
    return config.min_lr_ratio + (1.0 - config.min_lr_ratio) * 0.5 * (1.0 + math.cos(math.pi * progress))


def _mixed_precision(precision: str) -> str:
    if precision == "fp32":
        return "no"
    if precision == "bf16":
        return "bf16"
    return "bf16" if torch.cuda.is_available() and torch.cuda.is_bf16_supported() else "no"


def check_resume(recipe: Recipe, out: Path, config: dict) -> ckpt.CheckpointInfo | None:
    """The verified checkpoint a run in `out` resumes from, or None for a fresh run.

    Refused, by name: a corrupt or truncated checkpoint, one of another policy, one of another config.
    """
    latest = ckpt.latest(out / "checkpoints")
    if latest is None:
        return None
    info = ckpt.read_checkpoint(latest)
    ckpt.check_checkpoint_policy(info, recipe.policy_name)
    if info.manifest.get("config_hash") != config_hash(config, recipe.later_defaults):
        saved = ckpt.read_json(info.pretrained / TRAIN_CONFIG_FILE)
        diff = config_diff(saved, config) or ["(the saved config.json does not match its hash)"]
        raise NavmemError(f"{out} was trained with another config; it differs in {'; '.join(diff)}. Rerun with "
                          "the same settings to resume, or choose a new --out")
    return info


def init_checkpoint(path: str) -> Path:
    """The saved policy ``train.init_from`` names: a run, its ``latest`` or step checkpoint, or a saved policy."""
    from navmem.policies.loading import saved_policy_dir
    from navmem.policies.pretrained import is_pretrained

    try:
        directory = saved_policy_dir(path)
    except NavmemError as exc:
        raise NavmemError(f"train.init_from {path}: {exc}") from None
    if not is_pretrained(directory):
        raise NavmemError(f"train.init_from {path}: not a policy saved by navmem train (nor a run with checkpoints/latest)")
    return directory


def _build_data(recipe: Recipe, data_dir: Path | None, out: Path, accelerator: Any) -> DataBundle:
    # the main process generates (the data, or the DAgger rollouts beside a --data), the others then open it
    with accelerator.main_process_first():
        bundle = recipe.build_data(recipe.data, recipe.policy, Path(data_dir) if data_dir is not None else None,
                                   out / "data")
    if len(bundle.train) == 0:  # type: ignore[arg-type]
        raise NavmemError(f"{bundle.source or data_dir}: no training samples for recipe {recipe.name}")
    epoch_batches(len(bundle.train), recipe.train.batch_size, 0, 0)  # type: ignore[arg-type]
    return bundle


def data_fingerprint(bundle: DataBundle) -> str:
    """sha256 of the dataset's manifest (meta/info.json holds counts, config and no timestamps), or "".

    Not part of the config hash: the same dataset at another path resumes, other data is refused.
    """
    import hashlib

    roots = bundle.sources or ((bundle.source,) if bundle.source else ())
    infos = [Path(root) / "meta" / "info.json" for root in roots]
    if not infos or not all(info.is_file() for info in infos):
        return ""
    h = hashlib.sha256(infos[0].read_bytes())
    for info in infos[1:]:
        h.update(info.read_bytes())
    return h.hexdigest()


def _held_out_loss(policy: Any, bundle: DataBundle, config: TrainConfig, accelerator: Any) -> float | None:
    from accelerate.utils import send_to_device

    if bundle.val is None or len(bundle.val) == 0:  # type: ignore[arg-type]
        return None
    policy.eval()
    total, count = 0.0, 0
    with torch.no_grad(), accelerator.autocast():
        for batch in fixed_batches(bundle.val, bundle.collate, config.batch_size, config.eval_batches):
            total += float(policy.loss(send_to_device(batch, accelerator.device)))
            count += 1
    policy.train()
    return total / count


def train(recipe: Recipe, out: str | Path, data_dir: str | Path | None = None, minutes: float | None = None,
          progress: bool = True) -> TrainResult:
    """Train `recipe` into `out` (resuming it when it holds a checkpoint); see the module docstring."""
    from accelerate import Accelerator
    from accelerate.data_loader import prepare_data_loader
    from accelerate.utils import set_seed

    if minutes is not None and not minutes > 0:
        raise NavmemError(f"--minutes must be > 0, got {minutes:g}")
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise NavmemError(f"--out {out}: exists and is not a directory")
    if recipe.prepare_policy is not None:
        recipe = dataclasses.replace(recipe, policy=recipe.prepare_policy(recipe.policy))
    cfg = recipe.train
    recipe = dataclasses.replace(recipe, policy=resolve_backbone(recipe.policy))  # absolute path + sha in the hash
    config = run_config(recipe.sections())
    digest = config_hash(config, recipe.later_defaults)
    resume = check_resume(recipe, out, config)
    if cfg.deterministic and torch.cuda.is_available():
        os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
    # Without CUDA, accelerate starts its gloo process group only when told the run is on CPU; a
    # launched multi-process run on a CPU machine would otherwise train N independent copies.
    launched = int(os.environ.get("WORLD_SIZE", "1")) > 1
    on_cpu = not torch.cuda.is_available() and launched
    if not launched:
        # accelerate keeps one process-wide state that refuses another precision; a single process
        # calling `train` again (tests, notebooks) starts from a fresh one.
        from accelerate.state import AcceleratorState

        reset = getattr(AcceleratorState, "_reset_state", None)
        if callable(reset):
            reset(True)
    from accelerate.utils import DistributedDataParallelKwargs

    ddp = DistributedDataParallelKwargs(find_unused_parameters=cfg.find_unused_parameters)
    accelerator = Accelerator(mixed_precision=_mixed_precision(cfg.precision), split_batches=True, cpu=on_cpu,
                              kwargs_handlers=[ddp])
    main, rank, world = accelerator.is_main_process, accelerator.process_index, accelerator.num_processes
    if cfg.batch_size % world:
        raise NavmemError(f"train.batch_size={cfg.batch_size} must be divisible by the {world} processes")
    bundle = _build_data(recipe, Path(data_dir) if data_dir is not None else None, out, accelerator)
    if cfg.epochs > 0 or cfg.warmup_ratio > 0:  # the schedule in steps, now that the data's size is known
        cfg = resolve_schedule(cfg, len(bundle.train))  # type: ignore[arg-type]
        recipe = dataclasses.replace(recipe, train=cfg)
    fingerprint = data_fingerprint(bundle)
    if resume is not None and resume.manifest.get("data_fingerprint") != fingerprint:
        raise NavmemError(f"{out} was trained on other data than {bundle.source or 'this recipe builds'} "
                          "(its meta/info.json differs); rerun with the same --data to resume, or choose a new --out")

    previous_determinism = torch.are_deterministic_algorithms_enabled()
    # warn_only: an op without a deterministic kernel (EmbeddingBag's CUDA backward, say) warns instead
    # of stopping a GPU run; on CPU the kernels used here are deterministic and resumes are bit-exact.
    torch.use_deterministic_algorithms(cfg.deterministic, warn_only=True)
    try:
        set_seed(cfg.seed)  # the same initial weights on every process
        policy = recipe.build_policy(recipe.policy)
        check_policy(policy, recipe.policy_name)
        if resume is None and cfg.init_from:
            policy.load_trainable(init_checkpoint(cfg.init_from))  # fine-tuning: a resume has its own weights
        if cfg.lora_rank > 0:
            apply_lora(policy, cfg.lora_rank, cfg.lora_alpha, cfg.lora_dropout, recipe.policy_name)
        if cfg.gradient_checkpointing:
            enable = getattr(policy, "enable_gradient_checkpointing", None)
            if callable(enable):
                enable()
            elif main:
                print(f"navmem train: policy {recipe.policy_name!r} has no gradient checkpointing; "
                      "training without it", file=sys.stderr)
        policy.to(accelerator.device)
        optimizer = torch.optim.AdamW(optimizer_groups(policy, cfg.lr, recipe.policy_name), lr=cfg.lr,
                                      betas=(cfg.beta1, cfg.beta2), weight_decay=cfg.weight_decay)
        scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda s: lr_factor(s, cfg))
        model, optimizer = accelerator.prepare(LossModule(policy), optimizer)
        step, position = 0, Position()
        if resume is not None:
            policy.load_trainable(resume.pretrained)
            optimizer.load_state_dict(ckpt.torch_load_safe(resume.training_state / "optimizer.pt"))
            scheduler.load_state_dict(ckpt.torch_load_safe(resume.training_state / "scheduler.pt"))
            rng_file = resume.training_state / f"rng-{rank}.json"
            if rng_file.is_file():
                ckpt.set_rng_state(ckpt.read_json(rng_file))
            else:
                print(f"navmem train: {resume.path} was written by {resume.manifest.get('world_size')} processes; "
                      f"process {rank} starts a fresh RNG (the resume is not bit-exact)", file=sys.stderr)
            step = resume.step
            position = Position(int(resume.manifest["epoch"]), int(resume.manifest["batch_offset"]))
        else:
            set_seed(cfg.seed, device_specific=True)  # per-process dropout streams; process 0's is seed's own
        root = out / "checkpoints"
        if main:
            root.mkdir(parents=True, exist_ok=True)
            ckpt.remove_stale(root)
            ckpt.write_json_atomic(out / RUN_FILE, {"recipe": recipe.name, "policy": recipe.policy_name,
                                                     "config": config, "config_hash": digest,
                                                     "data": bundle.source, "world_size": world})
        accelerator.wait_for_everyone()
        return _run(recipe, out, config, digest, accelerator, policy, model, optimizer, scheduler, bundle,
                    step, position, resume, minutes, progress, prepare_data_loader)
    finally:
        torch.use_deterministic_algorithms(previous_determinism)


def _save(root: Path, step: int, position: Position, loss: float | None, recipe: Recipe, config: dict, digest: str,
          accelerator: Any, policy: Any, optimizer: Any, scheduler: Any, bundle: DataBundle) -> Path:
    """Write one checkpoint (every process adds its RNG state; the main process seals it)."""
    tmp = ckpt.temp_dir(root, step)
    if accelerator.is_main_process:
        ckpt.make_temp(root, step)
    accelerator.wait_for_everyone()
    state = tmp / ckpt.TRAINING_STATE_DIR
    ckpt.write_json_atomic(state / f"rng-{accelerator.process_index}.json", ckpt.rng_state())
    accelerator.wait_for_everyone()
    final = root / ckpt.step_name(step)
    if accelerator.is_main_process:
        cfg = recipe.train
        lora = ({"rank": cfg.lora_rank, "alpha": cfg.lora_alpha, "dropout": cfg.lora_dropout}
                if cfg.lora_rank > 0 else None)
        save_pretrained(policy, tmp / ckpt.PRETRAINED_DIR, recipe.policy_name, config_to_json(recipe.policy),
                        cfg.seed, lora, config)
        ckpt.torch_save_atomic(state / "optimizer.pt", optimizer.state_dict())
        ckpt.torch_save_atomic(state / "scheduler.pt", scheduler.state_dict())
        manifest = {"step": step, "epoch": position.epoch, "batch_offset": position.offset, "config_hash": digest,
                    "policy": recipe.policy_name, "recipe": recipe.name, "world_size": accelerator.num_processes,
                    "loss": loss, "data_fingerprint": data_fingerprint(bundle)}
        final = ckpt.finish(root, tmp, manifest, recipe.train.keep_checkpoints)
    accelerator.wait_for_everyone()
    return final


def _run(recipe: Recipe, out: Path, config: dict, digest: str, accelerator: Any, policy: Any, model: Any,
         optimizer: Any, scheduler: Any, bundle: DataBundle, step: int, position: Position,
         resume: ckpt.CheckpointInfo | None, minutes: float | None, progress: bool, prepare: Any) -> TrainResult:
    from tqdm import tqdm

    cfg = recipe.train
    main = accelerator.is_main_process
    root = out / "checkpoints"
    start_step = step
    log = MetricsLog(out, start_step) if main else None
    latest = resume.path if resume is not None else None
    loss_value: float | None = resume.manifest.get("loss") if resume is not None else None
    stopped = "finished" if step < cfg.steps else "already finished"
    deadline = time.monotonic() + 60.0 * minutes if minutes is not None else None

    def local(loader: Any) -> Any:
        return prepare(loader, device=accelerator.device, num_processes=accelerator.num_processes,
                       process_index=accelerator.process_index, split_batches=True, put_on_device=True)

    stream = batch_stream(bundle.train, bundle.collate, cfg.batch_size, cfg.seed, position, local)
    bar = tqdm(total=cfg.steps, initial=step, unit="step", desc=f"train {recipe.name}", file=sys.stderr,
               disable=not (main and progress), dynamic_ncols=True)
    samples_per_step = cfg.batch_size * cfg.grad_accum
    model.train()
    try:
        while step < cfg.steps:
            tick = time.perf_counter()
            losses = []
            for micro in range(cfg.grad_accum):
                batch, position = next(stream)
                sync = micro == cfg.grad_accum - 1
                with (contextlib.nullcontext() if sync else accelerator.no_sync(model)), accelerator.autocast():
                    loss = model(batch)
                    accelerator.backward(loss / cfg.grad_accum)
                losses.append(loss.detach().float())
            mean = accelerator.reduce(torch.stack(losses).mean(), reduction="mean")
            loss_value = float(mean)
            if not math.isfinite(loss_value):
                where = f"{latest} (step {int(latest.name)})" if latest is not None else "none (no step finished)"
                raise NavmemError(f"step {step + 1}: the training loss is {loss_value} (not finite); training "
                                  f"stopped before the optimiser step. The last good checkpoint is {where}; "
                                  "lower train.lr or check the data")
            if cfg.clip_norm > 0:
                accelerator.clip_grad_norm_(model.parameters(), cfg.clip_norm)
            lr = optimizer.param_groups[0]["lr"]
            optimizer.step()
            scheduler.step()
            optimizer.zero_grad(set_to_none=True)
            step += 1
            if log is not None:
                seconds = time.perf_counter() - tick
                log.write({"step": step, "loss": loss_value, "lr": lr, "epoch": position.epoch,
                           "samples_per_s": samples_per_step / seconds if seconds > 0 else None})
            bar.update(1)
            bar.set_postfix(loss=f"{loss_value:.4f}", lr=f"{lr:.2e}")
            if main and cfg.eval_every and step % cfg.eval_every == 0:
                val = _held_out_loss(policy, bundle, cfg, accelerator)
                if val is not None and log is not None:
                    log.write({"step": step, "val_loss": val})
            out_of_time = deadline is not None and time.monotonic() > deadline
            if main and out_of_time:
                accelerator.set_trigger()
            out_of_time = accelerator.check_trigger()  # every process stops at the same step
            if step % cfg.checkpoint_every == 0 or step == cfg.steps or out_of_time:
                latest = _save(root, step, position, loss_value, recipe, config, digest, accelerator, policy,
                               optimizer, scheduler, bundle)
                if main and recipe.export is not None:
                    recipe.export(policy, out, step)
            if out_of_time and step < cfg.steps:
                stopped = "time budget"
                break
    finally:
        bar.close()
        if log is not None:
            log.close()
    evaluation = _finish(recipe, out, config, digest, accelerator, policy, bundle, latest, stopped, step)
    accelerator.wait_for_everyone()
    return TrainResult(out, step, start_step, stopped, loss_value, latest, evaluation)


def _finish(recipe: Recipe, out: Path, config: dict, digest: str, accelerator: Any, policy: Any,
            bundle: DataBundle, latest: Path | None, stopped: str, step: int) -> dict | None:
    """The recipe's evaluation (once per checkpoint) and the report, on the main process."""
    if not accelerator.is_main_process:
        return None
    if recipe.export is not None:  # again: a run killed between its last checkpoint and the export heals
        recipe.export(policy, out, step)
    evaluation = None
    previous = ckpt.read_json(out / EVAL_FILE) if (out / EVAL_FILE).is_file() else None
    if previous is not None and previous.get("step") == step:
        evaluation = previous.get("metrics")
    elif recipe.evaluate is not None:
        policy.eval()
        with torch.no_grad():
            evaluation = recipe.evaluate(policy, EvalContext(out, bundle, accelerator.device, config))
        ckpt.write_json_atomic(out / EVAL_FILE, {"step": step, "metrics": evaluation})
    rows = read_metrics(out / "metrics.jsonl")
    write_report(out, recipe.name, config, digest, rows, str(latest) if latest else "none", evaluation, stopped)
    return evaluation
