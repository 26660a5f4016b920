"""Build an agent from its spec: the one place that maps agent names to builders.

Every builder has the signature `(sim, seed, checkpoint, options) -> Agent`: `checkpoint` is a
path or None, `options` are strings (from `--set key=value`) that the builder parses into typed
settings. Builders import their module lazily, so asking for "random" never imports torch.
`check_spec(spec)` refuses what can be refused without a simulator (an unknown name, a missing
checkpoint, a checkpoint given to a baseline, unknown or malformed options), so the evaluation
runner can call it before it writes anything; `build_agent(spec, sim, seed)` is what it calls
per episode.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from navmem.agents.base import Agent, AgentSpec
from navmem.errors import NavmemError
from navmem.sim.base import Simulator

Builder = Callable[[Simulator, int, "str | None", Mapping[str, str]], Agent]

_TRUE = ("1", "true", "yes", "on")
_FALSE = ("0", "false", "no", "off")


def _parse_value(agent: str, key: str, text: str, hint: Any) -> Any:
    """`text` as the type `hint` names (int, float, bool, str, or one of them | None)."""
    optional = False
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        optional = len(args) < len(typing.get_args(hint))
        hint = args[0] if len(args) == 1 else hint
    where = f"agent {agent!r} option {key}={text!r}"
    if optional and text.strip().lower() == "none":
        return None
    if hint is bool:
        low = text.strip().lower()
        if low in _TRUE or low in _FALSE:
            return low in _TRUE
        raise NavmemError(f"{where}: expected true or false")
    if hint is int:
        try:
            value = int(text)
        except ValueError:
            raise NavmemError(f"{where}: expected an integer") from None
        if abs(value) > 2**53:
            raise NavmemError(f"{where}: out of range")
        return value
    if hint is float:
        try:
            value = float(text)
        except ValueError:
            raise NavmemError(f"{where}: expected a number") from None
        if not math.isfinite(value) or abs(value) > 1e12:
            raise NavmemError(f"{where}: expected a finite number of sensible size")
        return value
    if hint is str:
        return text
    raise NavmemError(f"{where}: this option cannot be set from the command line")


def settable_fields(config_class: type) -> dict[str, Any]:
    """Field name -> type hint of the scalar fields of a dataclass config (what `--set` may change)."""
    hints = typing.get_type_hints(config_class)
    out = {}
    for f in dataclasses.fields(config_class):
        hint = hints[f.name]
        bare = [a for a in typing.get_args(hint) if a is not type(None)] or [hint]
        if f.init and len(bare) == 1 and bare[0] in (int, float, bool, str):
            out[f.name] = hint
    return out


def parse_options(agent: str, options: Mapping[str, str], fields: Mapping[str, Any]) -> dict[str, Any]:
    """Typed values of `options`; an unknown key is a NavmemError listing the valid ones."""
    unknown = sorted(set(options) - set(fields))
    if unknown:
        valid = ", ".join(sorted(fields)) or "none"
        raise NavmemError(f"agent {agent!r}: unknown option(s) {', '.join(unknown)}; valid options: {valid}")
    return {k: _parse_value(agent, k, v, fields[k]) for k, v in sorted(options.items())}


def _no_checkpoint(agent: str, checkpoint: str | None) -> None:
    if checkpoint is not None:
        raise NavmemError(f"agent {agent!r} takes no checkpoint (got --checkpoint {checkpoint})")


def _random_fields() -> dict[str, Any]:
    return {"p_stop": float}


def _random(sim: Simulator, seed: int, checkpoint: str | None, options: Mapping[str, str]) -> Agent:
    from navmem.agents.baselines import RandomAgent

    _no_checkpoint("random", checkpoint)
    return RandomAgent(seed=seed, **parse_options("random", options, _random_fields()))


def _oracle(sim: Simulator, seed: int, checkpoint: str | None, options: Mapping[str, str]) -> Agent:
    from navmem.agents.baselines import OracleAgent

    _no_checkpoint("oracle", checkpoint)
    parse_options("oracle", options, {})
    return OracleAgent(sim)


def _frontier_fields() -> dict[str, Any]:
    from navmem.agents.baselines import FrontierAgentConfig

    return settable_fields(FrontierAgentConfig)


# Named presets of the frontier agent (the benchmarks' baselines); their options still apply on top.
FRONTIER_PRESETS: dict[str, dict[str, str]] = {
    "frontier": {},
    "frontier-memory": {"memory": "objects"},  # remembers every object it has seen: what perfect memory buys
    "frontier-random": {"frontier_choice": "random"},  # random-frontier exploration
}


def _frontier_config(name: str, options: Mapping[str, str]) -> Any:
    """The `FrontierAgentConfig` of preset `name` with `options` on top (every value checked)."""
    from navmem.agents.baselines import FrontierAgentConfig

    settings = {**FRONTIER_PRESETS[name], **options}
    return FrontierAgentConfig(**parse_options(name, settings, _frontier_fields()))


def _frontier_builder(name: str) -> Builder:
    def build(sim: Simulator, seed: int, checkpoint: str | None, options: Mapping[str, str]) -> Agent:
        from navmem.agents.baselines import FrontierAgent

        _no_checkpoint(name, checkpoint)
        return FrontierAgent(sim, seed=seed, config=_frontier_config(name, options))

    return build


def _vlm_precheck(spec: AgentSpec) -> None:
    from navmem.agents.vlm import parse_vlm_options

    parse_vlm_options(spec.options, spec.checkpoint)


def _vlm(sim: Simulator, seed: int, checkpoint: str | None, options: Mapping[str, str]) -> Agent:
    # The compressed-memory navigator; without a checkpoint, the tiny random one (closed-loop smoke runs).
    from navmem.agents.vlm import build_vlm_agent

    return build_vlm_agent(sim, seed, checkpoint, options)


def _hiermem_module() -> types.ModuleType:
    import importlib

    try:
        return importlib.import_module("navmem.agents.hiermem")
    except ImportError as exc:
        raise NavmemError(f"agent 'hiermem': module navmem.agents.hiermem is missing or broken ({exc})") from None


def _hiermem_precheck(spec: AgentSpec) -> None:
    options = _hiermem_module().OPTIONS
    unknown = sorted(set(spec.options) - set(options))
    if unknown:
        raise NavmemError(f"agent 'hiermem': unknown option(s) {', '.join(unknown)}; valid options: {', '.join(options)}")


def _hiermem(sim: Simulator, seed: int, checkpoint: str | None, options: Mapping[str, str]) -> Agent:
    # Move-to-Anything's hierarchical-memory policy, imported only when asked.
    return _hiermem_module().build_hiermem_agent(sim, seed, checkpoint, options)


@dataclass(frozen=True)
class _Entry:
    build: Builder
    # The settable options (name -> type) of a baseline; None: `precheck` or the builder checks them.
    fields: Callable[[], dict[str, Any]] | None
    takes_checkpoint: bool
    # Checks a policy agent's spec (its module imports, its options parse) without loading a model.
    precheck: Callable[[AgentSpec], object] | None = None


_AGENTS: dict[str, _Entry] = {
    "random": _Entry(_random, _random_fields, False),
    "oracle": _Entry(_oracle, dict, False),
    **{name: _Entry(_frontier_builder(name), _frontier_fields, False) for name in FRONTIER_PRESETS},
    "vlm": _Entry(_vlm, None, True, _vlm_precheck),
    "hiermem": _Entry(_hiermem, None, True, _hiermem_precheck),
}

AGENT_NAMES: tuple[str, ...] = tuple(_AGENTS)


def _as_spec(spec: AgentSpec | str) -> AgentSpec:
    return AgentSpec(spec) if isinstance(spec, str) else spec


def check_spec(spec: AgentSpec | str) -> None:
    """Refuse a spec that cannot be built, without building it (no simulator, no model load)."""
    spec = _as_spec(spec)
    entry = _AGENTS.get(spec.name)
    if entry is None:
        raise NavmemError(f"unknown agent {spec.name!r}; choose one of: {', '.join(AGENT_NAMES)}")
    if not entry.takes_checkpoint:
        _no_checkpoint(spec.name, spec.checkpoint)
    elif spec.checkpoint is not None and not Path(spec.checkpoint).exists():
        raise NavmemError(f"--checkpoint {spec.checkpoint}: no such file or directory")
    if entry.precheck is not None:
        entry.precheck(spec)
    if entry.fields is not None:
        parse_options(spec.name, spec.options, entry.fields())
        if spec.name in FRONTIER_PRESETS:  # the choices of its string settings, before any worker starts
            _frontier_config(spec.name, spec.options)


def build_agent(spec: AgentSpec | str, sim: Simulator, seed: int = 0) -> Agent:
    """The agent of `spec` (a name of AGENT_NAMES is shorthand for a spec without checkpoint or options)."""
    spec = _as_spec(spec)
    check_spec(spec)
    return _AGENTS[spec.name].build(sim, int(seed), spec.checkpoint, dict(spec.options))
