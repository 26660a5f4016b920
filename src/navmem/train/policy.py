"""What a trainable policy gives the loop, and the helpers policies use to give it.

A policy is an ``nn.Module`` with:

* ``loss(batch) -> Tensor``: the scalar mean loss of one (local) batch, as the collator built it;
* ``parameter_groups(lr) -> list[dict]``: AdamW parameter groups (``{"params": [...], "lr": ...}``),
  frozen parameters excluded; a group may set its own ``lr`` (e.g. a projector at 10x), the schedule
  scales every group alike;
* ``save_trainable(directory)`` / ``load_trainable(directory)``: the trainable weights only, as
  safetensors (`navmem.policies.weights` does it for every policy here).

Optional, honoured when present: ``enable_gradient_checkpointing()`` (the loop calls it when
``train.gradient_checkpointing`` is set) and ``lora_target_modules() -> list[str]`` (the module names
LoRA wraps when ``train.lora_rank > 0``; a policy without it cannot take LoRA).

The loop trains the policy through `LossModule`, whose ``forward`` is the policy's ``loss``: DDP only
synchronises gradients of work that went through ``forward``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Protocol, runtime_checkable

from torch import Tensor, nn

from navmem.errors import NavmemError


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
