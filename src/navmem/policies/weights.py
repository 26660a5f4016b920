"""A policy's trainable weights as one safetensors file: what `save_trainable` / `load_trainable` write and read.

Only parameters that require grad are saved: frozen parts (a pretrained backbone, a LoRA base
layer) are rebuilt from the policy's config when it is loaded, so a checkpoint of a 3B model that
trains a compressor holds the compressor alone. Loading is all or nothing: the names and shapes
must be exactly the policy's trainable ones.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

from navmem.errors import NavmemError
from navmem.files import atomic_target

WEIGHTS_FILE = "model.safetensors"


def trainable_state(module: nn.Module) -> dict[str, Tensor]:
    """name -> tensor of every parameter that requires grad (contiguous CPU copies, for safetensors)."""
    return {n: p.detach().to("cpu").contiguous() for n, p in module.named_parameters() if p.requires_grad}


def save_trainable_safetensors(module: nn.Module, directory: Path, filename: str = WEIGHTS_FILE) -> Path:
    """Write the trainable parameters of `module` to ``directory/filename``; returns the path."""
    from safetensors.torch import save_file

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / filename
    with atomic_target(path) as tmp:  # a unique temporary name: two savers never share one
        save_file(trainable_state(module), str(tmp))
    return path


def load_trainable_safetensors(module: nn.Module, directory: Path, filename: str = WEIGHTS_FILE) -> None:
    """Copy the tensors of ``directory/filename`` into the trainable parameters of `module`.

    The names and shapes must be exactly the module's trainable ones: weights of another policy or
    another configuration are refused with the first differing names, never half-loaded.
    """
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    path = Path(directory) / filename
    if not path.is_file():
        raise NavmemError(f"{path}: missing trainable weights")
    try:
        tensors = load_file(str(path))
    except (SafetensorError, OSError, ValueError) as exc:
        raise NavmemError(f"{path}: not a readable safetensors file ({exc})") from None
    params = {n: p for n, p in module.named_parameters() if p.requires_grad}
    check_tensors_fit(path, tensors, params, "this policy")
    with torch.no_grad():
        for name, tensor in tensors.items():
            params[name].copy_(tensor.to(params[name].dtype))


def check_tensors_fit(path: Path, tensors: dict[str, Tensor], targets: dict[str, Tensor], what: str) -> None:
    """Refuse `tensors` (read from `path`) unless their names and shapes are exactly `targets`', naming the
    first that differ; `what` names the targets' owner ("this policy")."""
    extra, absent = sorted(set(tensors) - set(targets)), sorted(set(targets) - set(tensors))
    if extra or absent:
        raise NavmemError(f"{path}: weights do not fit {what} (unexpected {extra[:3]}, missing {absent[:3]})")
    for name, tensor in tensors.items():
        if tuple(tensor.shape) != tuple(targets[name].shape):
            raise NavmemError(f"{path}: {name} has shape {tuple(tensor.shape)}, {what}'s is "
                              f"{tuple(targets[name].shape)}")


def weight_decay_groups(module: nn.Module, lr: float,
                        exempt: Callable[[str, nn.Parameter], bool]) -> list[dict[str, Any]]:
    """Two AdamW groups of `module`'s trainable parameters at `lr`: those `exempt(name, p)` names get no
    weight decay, the rest the optimiser's own (parameter order kept, so optimiser state is stable)."""
    decay, no_decay = [], []
    for name, p in module.named_parameters():
        if p.requires_grad:
            (no_decay if exempt(name, p) else decay).append(p)
    return [{"params": decay, "lr": lr}, {"params": no_decay, "lr": lr, "weight_decay": 0.0}]
