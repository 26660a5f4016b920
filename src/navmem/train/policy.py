"""What a trainable policy gives the loop, and the helpers policies use to give it.

A policy is an ``nn.Module`` with:

* ``loss(batch) -> Tensor``: the scalar mean loss of one (local) batch, as the collator built it;
* ``parameter_groups(lr) -> list[dict]``: AdamW parameter groups (``{"params": [...], "lr": ...}``),
  frozen parameters excluded; a group may set its own ``lr`` (e.g. a projector at 10x), the schedule
  scales every group alike;
* ``save_trainable(directory)`` / ``load_trainable(directory)``: the trainable weights only, as
  safetensors (`save_trainable_safetensors` / `load_trainable_safetensors` do it for most policies).

Optional, honoured when present: ``enable_gradient_checkpointing()`` (the loop calls it when
``train.gradient_checkpointing`` is set) and ``lora_target_modules() -> list[str]`` (the module names
LoRA wraps when ``train.lora_rank > 0``; a policy without it cannot take LoRA).

The loop trains the policy through `LossModule`, whose ``forward`` is the policy's ``loss``: DDP only
synchronises gradients of work that went through ``forward``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import torch
from torch import Tensor, nn

from navmem.errors import NavmemError
from navmem.files import atomic_target

TRAINABLE_FILE = "trainable.safetensors"


@runtime_checkable
class TrainablePolicy(Protocol):
    """The contract `navmem.train.loop.train` codes against."""

    def loss(self, batch: dict[str, Any]) -> Tensor:
        """Scalar mean loss of one batch."""
        ...

    def parameter_groups(self, lr: float) -> list[dict[str, Any]]:
        """AdamW parameter groups of the trainable parameters; frozen ones are left out."""
        ...

    def save_trainable(self, directory: Path) -> None:
        """Write the trainable weights into `directory` (safetensors)."""
        ...

    def load_trainable(self, directory: Path) -> None:
        """Read back what `save_trainable` wrote; NavmemError when it does not fit this policy."""
        ...


class LossModule(nn.Module):
    """``forward(batch) = policy.loss(batch)``, so accelerate/DDP wrap one module whose forward is the loss."""

    def __init__(self, policy: nn.Module) -> None:
        """Wrap `policy` (registered as a submodule, so parameters and state stay the policy's)."""
        super().__init__()
        self.policy = policy

    def forward(self, batch: dict[str, Any]) -> Tensor:
        """The policy's loss on `batch`."""
        return self.policy.loss(batch)


def check_policy(policy: Any, name: str) -> None:
    """NavmemError naming what is missing when `policy` does not meet the contract."""
    if not isinstance(policy, nn.Module):
        raise NavmemError(f"policy {name!r}: the builder must return an nn.Module, got {type(policy).__name__}")
    missing = [m for m in ("loss", "parameter_groups", "save_trainable", "load_trainable")
               if not callable(getattr(policy, m, None))]
    if missing:
        raise NavmemError(f"policy {name!r} lacks {', '.join(missing)} (see navmem.train.policy)")


def trainable_state(module: nn.Module) -> dict[str, Tensor]:
    """name -> tensor of every parameter that requires grad (contiguous CPU copies, for safetensors)."""
    return {n: p.detach().to("cpu").contiguous() for n, p in module.named_parameters() if p.requires_grad}


def save_trainable_safetensors(module: nn.Module, directory: Path, filename: str = TRAINABLE_FILE) -> Path:
    """Write the trainable parameters of `module` to ``directory/filename``; returns the path."""
    from safetensors.torch import save_file

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / filename
    with atomic_target(path) as tmp:  # a unique temporary name: two savers never share one
        save_file(trainable_state(module), str(tmp))
    return path


def load_trainable_safetensors(module: nn.Module, directory: Path, filename: str = TRAINABLE_FILE) -> None:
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
    extra, absent = sorted(set(tensors) - set(params)), sorted(set(params) - set(tensors))
    if extra or absent:
        raise NavmemError(f"{path}: weights do not fit this policy (unexpected {extra[:3]}, missing {absent[:3]})")
    for name, tensor in tensors.items():
        if tuple(tensor.shape) != tuple(params[name].shape):
            raise NavmemError(f"{path}: {name} has shape {tuple(tensor.shape)}, this policy's is "
                              f"{tuple(params[name].shape)}")
    with torch.no_grad():
        for name, tensor in tensors.items():
            params[name].copy_(tensor.to(params[name].dtype))


def apply_lora(policy: nn.Module, rank: int, alpha: float, dropout: float, name: str) -> list[str]:
    """Inject LoRA adapters (peft) into the policy's ``lora_target_modules()``; returns the adapter names.

    Only the wrapped layers' base weights are frozen: peft would freeze every other parameter too,
    but a policy's own trainable parts (a projector, the memory MLPs) keep training beside the
    adapters, so their ``requires_grad`` is restored.
    """
    targets = getattr(policy, "lora_target_modules", None)
    if not callable(targets):
        raise NavmemError(f"policy {name!r} has no lora_target_modules(); train.lora_rank must stay 0")
    modules = list(targets())
    if not modules:
        raise NavmemError(f"policy {name!r} names no LoRA target modules")
    from peft import LoraConfig, inject_adapter_in_model

    before = {n: p.requires_grad for n, p in policy.named_parameters()}
    config = LoraConfig(r=int(rank), lora_alpha=float(alpha), lora_dropout=float(dropout), target_modules=modules)
    inject_adapter_in_model(config, policy)
    adapters = []
    for n, p in policy.named_parameters():
        if "lora_" in n:
            p.requires_grad_(True)
            adapters.append(n)
        elif ".base_layer." in n:
            p.requires_grad_(False)
        else:
            p.requires_grad_(before.get(n, False))
    return adapters


def optimizer_groups(policy: nn.Module, lr: float, name: str) -> list[dict[str, Any]]:
    """The policy's parameter groups, checked: no frozen parameter, none twice; trainable parameters the
    policy did not place (LoRA adapters injected after it was built) join one extra group at `lr`."""
    groups = [dict(g) for g in policy.parameter_groups(lr)]
    seen: set[int] = set()
    for i, group in enumerate(groups):
        group["params"] = list(group["params"])
        for p in group["params"]:
            if not p.requires_grad:
                raise NavmemError(f"policy {name!r}: parameter group {i} holds a frozen parameter")
            if id(p) in seen:
                raise NavmemError(f"policy {name!r}: a parameter appears in two parameter groups")
            seen.add(id(p))
    rest = [p for p in policy.parameters() if p.requires_grad and id(p) not in seen]
    if rest:
        groups.append({"params": rest, "lr": lr, "name": "unplaced"})
    if not any(g["params"] for g in groups):
        raise NavmemError(f"policy {name!r} has no trainable parameter")
    return groups
