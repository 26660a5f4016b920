"""`navmem primitives FILE`: Move-to-Anything's Tab. 7 — navigation primitives of R2R/RxR instructions.

FILE is in the VLN-CE layout, `{"episodes": [{"instruction": {"instruction_text": ...}, ...}, ...]}`,
gzip-compressed (`*.json.gz`, as VLN-CE ships R2R and RxR) or plain JSON. Clauses are classified by the
documented rules of `navmem.data.pipelines.primitives`, or by a chat model with `--chat-base-url`.
"""

from __future__ import annotations

import argparse
import json
import os
from collections.abc import Callable
from pathlib import Path

from navmem.cli.argtypes import float_in, int_in
from navmem.errors import NavmemError
from navmem.jsonfile import read_json

HELP = "classify R2R/RxR instruction clauses into navigation primitives and print Move-to-Anything's Tab. 7"

# RxR's longest instructions hold a few thousand characters; clause splitting grows faster than
# linearly with length, so one pathological instruction could stall the whole table.
MAX_INSTRUCTION_CHARS = 20_000


def read_vlnce_instructions(path: str | Path, language: str | None = None) -> list[str]:
    """Every `episodes[].instruction.instruction_text` of a VLN-CE json(.gz) file, in file order.

    With `language` (e.g. "en"), RxR episodes whose `instruction.language` does not start with it are
    skipped; episodes without a language field (R2R) are kept.
    """
    path = Path(path)
    if not path.is_file():
        raise NavmemError(f"{path}: no such file")
    try:
        data = read_json(path, "VLN-CE json.gz file")
    except NavmemError as exc:
        raise NavmemError(f"{path}: not a VLN-CE json.gz file ({str(exc).removeprefix(f'{path}: ')})") from None
    if not isinstance(data, dict) or not isinstance(data.get("episodes"), list):
        found = sorted(data)[:5] if isinstance(data, dict) else type(data).__name__
        raise NavmemError(f"{path}: expected the VLN-CE layout {{\"episodes\": [...]}}, found {found}")
    texts: list[str] = []
    for i, episode in enumerate(data["episodes"]):
        instruction = episode.get("instruction") if isinstance(episode, dict) else None
        value = instruction.get("instruction_text") if isinstance(instruction, dict) else None
        if not isinstance(value, str):
            raise NavmemError(f"{path}: episodes[{i}].instruction.instruction_text is missing or not text")
        if len(value) > MAX_INSTRUCTION_CHARS:
            raise NavmemError(
                f"{path}: episodes[{i}].instruction.instruction_text has {len(value)} characters, "
                f"more than {MAX_INSTRUCTION_CHARS}"
            )
        lang = instruction.get("language")
        if language and isinstance(lang, str) and not lang.lower().startswith(language.lower()):
            continue
        texts.append(value)
    if not texts:
        what = f" in language {language!r}" if language else ""
        raise NavmemError(f"{path}: no instructions{what}")
    return texts


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The verb's options."""
    parser.add_argument("file", help="VLN-CE instructions file, e.g. R2R_VLNCE_v1-3/val_seen/val_seen.json.gz")
    parser.add_argument("--language", default=None,
                        help="keep only RxR instructions whose language starts with this, e.g. en (rules read English)")
    parser.add_argument("--limit", type=int_in(1, 10**9), default=None, help="analyse only the first N instructions")
    parser.add_argument("--chat-base-url", default=None,
                        help="classify with a chat model at this OpenAI-compatible base URL (default: rules)")
    parser.add_argument("--chat-model", default=os.environ.get("NAVMEM_CHAT_MODEL", "gpt-4o"),
                        help="chat model name (default $NAVMEM_CHAT_MODEL or gpt-4o)")
    parser.add_argument("--chat-api-key-env", default="OPENAI_API_KEY",
                        help="environment variable holding the API key (default OPENAI_API_KEY)")
    parser.add_argument("--chat-timeout", type=float_in(0.1, 3600.0), default=60.0, help="seconds per chat request (default 60)")
    parser.add_argument("--chat-cache", default=None,
                        help="cache chat replies in this directory, so a rerun asks nothing twice")
    parser.add_argument("--json", action="store_true", help="print the counts as JSON instead of the table")


def _chat_complete(args: argparse.Namespace) -> Callable[[list[dict]], str]:
    """A `complete(messages) -> str` over `navmem.data.chat` (retries, backoff, optional disk cache)."""
    from navmem.data.chat import ChatClient, ChatSettings

    settings = ChatSettings(
        base_url=args.chat_base_url, model=args.chat_model, api_key_env=args.chat_api_key_env,
        timeout_s=args.chat_timeout, max_tokens=512, cache_dir=args.chat_cache or "",
    )  # fmt: skip
    client = ChatClient(settings)

    def complete(messages: list[dict]) -> str:
        return client.complete(messages, key="primitives").text

    return complete


def run(args: argparse.Namespace) -> int:
    """Read, classify, print the table (or JSON)."""
    from navmem.data.pipelines.primitive_stats import (
        ChatPrimitiveClassifier,
        analyse_instructions,
        format_table,
        rule_classifier,
    )
    from navmem.data.pipelines.primitives import PRIMITIVES

    if args.limit is not None and args.limit < 1:
        raise NavmemError(f"--limit must be >= 1, got {args.limit}")
    texts = read_vlnce_instructions(args.file, args.language)
    if args.limit is not None:
        texts = texts[: args.limit]
    if args.chat_base_url:
        classifier = ChatPrimitiveClassifier(_chat_complete(args))
        name = f"chat model {args.chat_model} at {args.chat_base_url}"
    else:
        classifier, name = rule_classifier, "rules"
    stats = analyse_instructions(texts, classifier)
    if args.json:
        out = {
            "file": str(args.file),
            "classifier": name,
            "instructions": stats.instructions,
            "clauses": stats.total_clauses,
            "per_primitive": {
                p.value: {"clauses": stats.clauses[p], "instructions": stats.containing[p]} for p in PRIMITIVES
            },
            "notes": dict(stats.notes),
        }
        print(json.dumps(out, indent=2))
    else:
        print(format_table(stats, Path(args.file).name, name))
    return 0
