"""LoRA adapters (peft) on a policy's ``lora_target_modules()``: for training with ``train.lora_rank > 0``
and again when a saved policy of such a run is loaded, so its adapters' weights have somewhere to go."""

from __future__ import annotations

from torch import nn

from navmem.errors import NavmemError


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
