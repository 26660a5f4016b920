"""A small client for any OpenAI-compatible chat endpoint: timeouts, retries with backoff, a disk cache.

Data pipelines ask a chat model one question per episode (rewrite this instruction, is this
instruction right for this image, which primitive is this clause). `ChatClient.complete(messages,
key)` sends one chat completion and returns the reply text. Three things make that safe at scale:

- **Timeouts and retries.** Every request has a timeout; timeouts, dropped connections, HTTP 429
  and 5xx are retried up to `max_retries` times after waits of `backoff_s`, 2·`backoff_s`, ...
  (capped at `backoff_max_s`). Other HTTP errors (400, 401, 404: a wrong model name or key) fail at
  once with a `ChatError`: retrying them only burns time. The openai client's own retries are
  switched off so that these are the only ones.
- **A cache keyed by episode and prompt.** With `cache_dir` set, a reply is stored under
  `cache_dir/<key>/<sha256 of model + messages + sampling settings>.json` (written atomically), and
  the same question is never sent twice: a rerun of a generation job pays nothing for what it
  already asked. The key is usually the episode id, so one episode's entries sit together.
- **Settings from the environment.** `base_url`, `model` and the API key default to
  `$NAVMEM_CHAT_BASE_URL`, `$NAVMEM_CHAT_MODEL` and `$OPENAI_API_KEY` (the variable's name is a
  setting, never the key itself, so configs saved next to datasets hold no secrets). Local servers
  (vLLM, llama.cpp, Ollama) ignore the key, so a missing one is sent as "EMPTY".

Images travel as base64 PNG data URLs inside the user message (`user_message(text, images)`), the
form every OpenAI-compatible vision server accepts.
"""

from __future__ import annotations

import base64
import hashlib
import json
import os
import re
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from navmem.errors import NavmemError
from navmem.files import atomic_write_text, encode_png

BASE_URL_ENV = "NAVMEM_CHAT_BASE_URL"
MODEL_ENV = "NAVMEM_CHAT_MODEL"
RETRYABLE_STATUS = frozenset({408, 409, 429})  # plus every 5xx

Message = dict[str, Any]


class ChatError(NavmemError):
    """A chat request failed for good (after its retries, or with a non-retryable HTTP error)."""


@dataclass(frozen=True)
class ChatSettings:
    """Where the chat model lives and how patiently to ask it (flat, saved with every dataset)."""

    base_url: str = ""  # "" -> $NAVMEM_CHAT_BASE_URL, e.g. "http://localhost:8000/v1"
    model: str = ""  # "" -> $NAVMEM_CHAT_MODEL
    api_key_env: str = "OPENAI_API_KEY"  # the variable holding the key (never the key itself)
    timeout_s: float = 60.0
    max_retries: int = 4
    backoff_s: float = 1.0
    backoff_max_s: float = 30.0
    temperature: float = 0.0  # 0: the same prompt gets the same answer, as far as the server allows
    max_tokens: int = 96
    cache_dir: str = ""  # "" -> no cache


@dataclass(frozen=True)
class ChatReply:
    """One answer: its text, whether it came from the cache, and how many HTTP requests it took."""

    text: str
    cached: bool
    attempts: int


def image_data_url(rgb: np.ndarray) -> str:
    """An (H, W, 3) uint8 image as a `data:image/png;base64,...` URL."""
    arr = np.asarray(rgb)
    if arr.ndim != 3 or arr.shape[2] != 3 or arr.dtype != np.uint8:
        raise NavmemError(f"image must be an (H, W, 3) uint8 array, got {arr.shape} {arr.dtype}")
    return "data:image/png;base64," + base64.b64encode(encode_png(arr)).decode("ascii")


def system_message(text: str) -> Message:
    """A system turn."""
    return {"role": "system", "content": text}


def user_message(text: str, images: Sequence[np.ndarray] = ()) -> Message:
    """A user turn: the text, then each image as an `image_url` part (plain text when there are none)."""
    if not images:
        return {"role": "user", "content": text}
    parts: list[dict[str, Any]] = [{"type": "text", "text": text}]
    parts += [{"type": "image_url", "image_url": {"url": image_data_url(im)}} for im in images]
    return {"role": "user", "content": parts}


def backoff_delays(settings: ChatSettings) -> list[float]:
    """The waits before retry 1, 2, ...: exponential from `backoff_s`, capped at `backoff_max_s`."""
    return [min(settings.backoff_max_s, settings.backoff_s * 2.0**k) for k in range(settings.max_retries)]


class ChatClient:
    """Chat completions with retries and a cache (see the module docstring)."""

    def __init__(self, settings: ChatSettings, sleep: Callable[[float], None] = time.sleep) -> None:
        """Resolve the endpoint now (so a missing URL fails before any work); `sleep` is injectable for tests."""
        self.settings = settings
        self.base_url = settings.base_url or os.environ.get(BASE_URL_ENV, "")
        self.model = settings.model or os.environ.get(MODEL_ENV, "")
        if not self.base_url:
            raise NavmemError(f"chat settings name no endpoint: set base_url or ${BASE_URL_ENV}")
        if not self.model:
            raise NavmemError(f"chat settings name no model: set model or ${MODEL_ENV}")
        if settings.timeout_s <= 0 or settings.max_retries < 0 or settings.backoff_s < 0:
            raise NavmemError(
                f"chat settings: timeout_s {settings.timeout_s} must be > 0, max_retries "
                f"{settings.max_retries} and backoff_s {settings.backoff_s} >= 0"
            )
        self._sleep = sleep
        self._client: Any = None
        self.requests_sent = 0  # HTTP requests actually made (failed attempts included)
        self.cache_hits = 0

    def complete(self, messages: Sequence[Message], key: str) -> ChatReply:
        """The reply text to `messages`; from the cache under `key` when this exact question was asked."""
        path = self._cache_path(messages, key)
        if path is not None and path.is_file():
            try:
                text = str(json.loads(path.read_text())["reply"])
            except (ValueError, KeyError, TypeError):
                text = None  # a damaged entry is asked again and overwritten
            if text is not None:
                self.cache_hits += 1
                return ChatReply(text, cached=True, attempts=0)
        text, attempts = self._send(list(messages))
        if path is not None:
            # unique temporary name: two workers asking the same question never share one
            atomic_write_text(path, json.dumps({"model": self.model, "key": key, "reply": text}))
        return ChatReply(text, cached=False, attempts=attempts)

    def close(self) -> None:
        """Close the HTTP connection pool (safe to call twice)."""
        if self._client is not None:
            self._client.close()
            self._client = None

    # ----------------------------------------------------------------- internals
    def _cache_path(self, messages: Sequence[Message], key: str) -> Path | None:
        if not self.settings.cache_dir:
            return None
        s = self.settings
        blob = json.dumps(
            {"model": self.model, "messages": list(messages), "temperature": s.temperature, "max_tokens": s.max_tokens},
            sort_keys=True,
        )
        digest = hashlib.sha256(blob.encode("utf-8")).hexdigest()
        folder = re.sub(r"[^A-Za-z0-9._-]", "_", key) or "_"
        return Path(s.cache_dir) / folder / f"{digest}.json"

    def _openai(self) -> Any:
        if self._client is None:
            import openai  # lazy: the import costs a second and most runs never chat

            self._client = openai.OpenAI(
                base_url=self.base_url,
                api_key=os.environ.get(self.settings.api_key_env) or "EMPTY",
                timeout=self.settings.timeout_s,
                max_retries=0,  # ours are the only retries
            )
        return self._client

    def _send(self, messages: list[Message]) -> tuple[str, int]:
        import openai

        client = self._openai()
        delays = backoff_delays(self.settings)
        last = ""
        for attempt in range(len(delays) + 1):
            if attempt:
                self._sleep(delays[attempt - 1])
            self.requests_sent += 1
            try:
                response = client.chat.completions.create(
                    model=self.model,
                    messages=messages,
                    temperature=self.settings.temperature,
                    max_tokens=self.settings.max_tokens,
                )
            except openai.APIStatusError as exc:
                status = int(exc.status_code)
                last = f"HTTP {status}: {exc.message}"
                if status in RETRYABLE_STATUS or status >= 500:
                    continue
                raise ChatError(f"chat request to {self.base_url} (model {self.model!r}) failed: {last}") from None
            except (openai.APITimeoutError, openai.APIConnectionError) as exc:
                last = f"{type(exc).__name__}: {exc}"
                continue
            try:
                content = response.choices[0].message.content
            except (AttributeError, IndexError, TypeError):
                raise ChatError(f"chat reply from {self.base_url} has no choices[0].message") from None
            return ("" if content is None else str(content)), attempt + 1
        raise ChatError(
            f"chat request to {self.base_url} (model {self.model!r}) failed after "
            f"{len(delays) + 1} attempts; last error: {last}"
        )
