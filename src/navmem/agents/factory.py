"""Build an agent from its spec: the one place that maps agent names to builders.

Every builder has the signature `(sim, seed, checkpoint, options) -> Agent`: `checkpoint` is a
path or None, `options` are strings (from `--set key=value`) that the builder parses into typed
settings with `navmem.config`, the one settings parser. Builders import their module lazily, so asking for "random" never imports torch.
`check_spec(spec)` refuses what can be refused without a simulator (an unknown name, a missing
checkpoint, a checkpoint given to a baseline, unknown or malformed options), so the evaluation
runner can call it before it writes anything; `build_agent(spec, sim, seed)` is what it calls
per episode.
"""

from __future__ import annotations

import types
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from navmem.agents.base import Agent, AgentSpec
from navmem.config import parse_settings, settings_of
from navmem.errors import NavmemError
from navmem.sim.base import Simulator

Builder = Callable[[Simulator, int, "str | None", Mapping[str, str]], Agent]

def settable_fields(config_class: type) -> dict[str, Any]:
    """Field name -> type hint of the settable top-level fields of a dataclass config (what `--set` may change)."""
    return {key: setting.hint for key, setting in settings_of(config_class).items() if "." not in key}


def parse_options(agent: str, options: Mapping[str, str], fields: Mapping[str, Any]) -> dict[str, Any]:
    """Typed values of `options` (`navmem.config` parses them); an unknown key or a bad value is a
    NavmemError that names the agent, the key and the valid keys or the expected type."""
    return parse_settings(fields, options, where=f"agent {agent!r}: ")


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
    from navmem.agents.frontier import FrontierAgentConfig

    return settable_fields(FrontierAgentConfig)


# Named presets of the frontier agent (the benchmarks' baselines); their options still apply on top.
FRONTIER_PRESETS: dict[str, dict[str, str]] = {
    "frontier": {},
    "frontier-memory": {"memory": "objects"},  # remembers every object it has seen: what perfect memory buys
    "frontier-random": {"frontier_choice": "random"},  # random-frontier exploration
}


def _frontier_config(name: str, options: Mapping[str, str]) -> Any:
    """The `FrontierAgentConfig` of preset `name` with `options` on top (every value checked)."""
    from navmem.agents.frontier import FrontierAgentConfig

    settings = {**FRONTIER_PRESETS[name], **options}
    return FrontierAgentConfig(**parse_options(name, settings, _frontier_fields()))


def _frontier_builder(name: str) -> Builder:
    def build(sim: Simulator, seed: int, checkpoint: str | None, options: Mapping[str, str]) -> Agent:
        from navmem.agents.frontier import FrontierAgent

        _no_checkpoint(name, checkpoint)
        return FrontierAgent(sim, seed=seed, config=_frontier_config(name, options))

    return build


def _astra_precheck(spec: AgentSpec) -> None:
    from navmem.agents.vlm import parse_vlm_options

    parse_vlm_options(spec.options, spec.checkpoint, agent=spec.name)


def _astra(sim: Simulator, seed: int, checkpoint: str | None, options: Mapping[str, str]) -> Agent:
    # AstraNav-Memory's compressed-memory navigator; without a checkpoint, the tiny random one (smoke runs).
    from navmem.agents.vlm import build_vlm_agent

    return build_vlm_agent(sim, seed, checkpoint, options)


def _hiermem_module() -> types.ModuleType:
    import importlib

    try:
        return importlib.import_module("navmem.agents.hiermem")
    except ImportError as exc:
        raise NavmemError(f"agent 'hiermem': module navmem.agents.hiermem is missing or broken ({exc})") from None


def _hiermem_precheck(spec: AgentSpec) -> None:
    # keys and types here, before any worker starts; which options apply (a checkpoint or not) the builder says
    parse_settings(_hiermem_module().OPTION_TYPES, spec.options, where=f"agent {spec.name!r}: ")


def _hiermem_run_defaults(spec: AgentSpec) -> tuple[dict[str, str], str]:
    # the decision rule recorded for this step of its run (calibrated stop threshold, sampling) where the
    # command sets none of it
    if spec.checkpoint is None:
        return {}, ""
    found = _hiermem_module().run_decision(spec.checkpoint)
    if found is None:
        return {}, ""
    options, path = found
    extra = {k: v for k, v in options.items() if k not in spec.options}
    if not extra:
        return {}, ""
    said = ", ".join(f"{k}={v}" for k, v in extra.items())
    return extra, f"{said} from {path} (--set {next(iter(extra))}=... overrides)"


def _hiermem(sim: Simulator, seed: int, checkpoint: str | None, options: Mapping[str, str]) -> Agent:
    # Move-to-Anything's hierarchical-memory policy, imported only when asked.
    return _hiermem_module().build_hiermem_agent(sim, seed, checkpoint, options)


def _remote_precheck(spec: AgentSpec) -> None:
    from navmem.agents.remote import remote_options

    remote_options(spec.options)


def _remote(sim: Simulator, seed: int, checkpoint: str | None, options: Mapping[str, str]) -> Agent:
    # an agent served by `navmem serve` elsewhere; only the client is imported, nothing of the server
    from navmem.agents.remote import build_remote_agent

    return build_remote_agent(sim, seed, checkpoint, options)


@dataclass(frozen=True)
class _Entry:
    build: Builder
    # The settable options (name -> type) of a baseline; None: `precheck` or the builder checks them.
    fields: Callable[[], dict[str, Any]] | None
    takes_checkpoint: bool
    # Checks a policy agent's spec (its module imports, its options parse) without loading a model.
    precheck: Callable[[AgentSpec], object] | None = None
    # Options a checkpoint's run supplies when the command leaves them out, and a line saying so.
    run_defaults: Callable[[AgentSpec], tuple[dict[str, str], str]] | None = None


_AGENTS: dict[str, _Entry] = {
    "random": _Entry(_random, _random_fields, False),
    "oracle": _Entry(_oracle, dict, False),
    **{name: _Entry(_frontier_builder(name), _frontier_fields, False) for name in FRONTIER_PRESETS},
    "astra": _Entry(_astra, None, True, _astra_precheck),
    "hiermem": _Entry(_hiermem, None, True, _hiermem_precheck, _hiermem_run_defaults),
    "remote": _Entry(_remote, None, False, _remote_precheck),
}

AGENT_NAMES: tuple[str, ...] = tuple(_AGENTS)
# Other names an agent answers to: "vlm" was the compressed-memory navigator's first name, kept so that
# old commands and run directories still work. A spec keeps the name it was given (a run records it,
# and a resume compares it), so `--agent vlm` writes what it always wrote.
ALIASES: dict[str, str] = {"vlm": "astra"}
# Every name `--agent` accepts.
ACCEPTED_NAMES: tuple[str, ...] = (*AGENT_NAMES, *ALIASES)


def canonical_name(name: str) -> str:
    """The agent a name stands for ("vlm" -> "astra"); unknown names come back unchanged."""
    return ALIASES.get(name, name)


def _as_spec(spec: AgentSpec | str) -> AgentSpec:
    return AgentSpec(spec) if isinstance(spec, str) else spec


def check_spec(spec: AgentSpec | str) -> None:
    """Refuse a spec that cannot be built, without building it (no simulator, no model load)."""
    spec = _as_spec(spec)
    entry = _AGENTS.get(canonical_name(spec.name))
    if entry is None:
        aliases = "; ".join(f"{alias} is an alias of {name}" for alias, name in ALIASES.items())
        raise NavmemError(f"unknown agent {spec.name!r}; choose one of: {', '.join(AGENT_NAMES)} ({aliases})")
    if not entry.takes_checkpoint:
        _no_checkpoint(spec.name, spec.checkpoint)
    elif spec.checkpoint is not None and not Path(spec.checkpoint).exists():
        raise NavmemError(f"--checkpoint {spec.checkpoint}: no such file or directory")
    elif spec.checkpoint is not None:
        from navmem.policies.loading import check_saved_tower

        check_saved_tower(spec.checkpoint)  # the tower it was trained on, before any worker or file
    if entry.precheck is not None:
        entry.precheck(spec)
    if entry.fields is not None:
        parse_options(spec.name, spec.options, entry.fields())
        if spec.name in FRONTIER_PRESETS:  # the choices of its string settings, before any worker starts
            _frontier_config(spec.name, spec.options)


def with_run_defaults(spec: AgentSpec | str) -> tuple[AgentSpec, str]:
    """`spec` with the options its checkpoint's run supplies (a hiermem run's calibrated stop threshold)
    where the spec leaves them out, and a line saying what was taken ("" when nothing): an evaluation
    records them as if they had been given, so its run key and report say which threshold it used."""
    spec = _as_spec(spec)
    entry = _AGENTS.get(canonical_name(spec.name))
    if entry is None or entry.run_defaults is None:
        return spec, ""
    extra, note = entry.run_defaults(spec)
    if not extra:
        return spec, ""
    return AgentSpec(spec.name, spec.checkpoint, {**spec.options, **extra}), note


def build_agent(spec: AgentSpec | str, sim: Simulator, seed: int = 0) -> Agent:
    """The agent of `spec` (a name of ACCEPTED_NAMES is shorthand for a spec without checkpoint or options)."""
    spec = _as_spec(spec)
    check_spec(spec)
    return _AGENTS[canonical_name(spec.name)].build(sim, int(seed), spec.checkpoint, dict(spec.options))
