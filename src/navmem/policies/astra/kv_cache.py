"""The streaming memory's key/value cache: a stock `DynamicCache` whose layers grow in place.

`StreamingMemory` (`navmem.policies.astra.memory`) appends a frame segment at every step and a few
generated tokens at every decision, then crops back to the memory. Stock layers concatenate on
every update; these write into a buffer, so the model's attention code sees a stock cache while
an update costs only the new positions.
"""

from __future__ import annotations

from typing import Any

from torch import Tensor
from transformers import DynamicCache
from transformers.cache_utils import DynamicLayer


class GrowableLayer(DynamicLayer):
    """A `DynamicLayer` that writes into a preallocated buffer instead of concatenating.

    Stock `DynamicLayer.update` is `torch.cat([keys, new])`: every generated token copies the whole
    cache, so a decision at 500 frames would cost ~13 copies of ~100 MB (tiny model) for ~13 tokens of
    work. Here the buffer grows geometrically (by a quarter plus 256 positions: amortised O(new
    tokens) per update, at most ~25% spare memory), `keys`/`values` are views of the filled part,
    and `crop` only moves the end — a decision then costs what attention reads, nothing more.
    """

    def lazy_initialization(self, key_states: Tensor, value_states: Tensor) -> None:
        """An empty buffer of the states' device, dtype and head layout (the first update sizes it)."""
        self.device = key_states.device
        self._length = 0
        self._k = key_states.new_empty(self._shape(key_states, 0))
        self._v = value_states.new_empty(self._shape(value_states, 0))
        self.is_initialized = True
        self._sync()

    @staticmethod
    def _shape(t: Tensor, capacity: int) -> tuple[int, ...]:
        return (*t.shape[:-2], capacity, t.shape[-1])

    def _sync(self) -> None:
        self.keys = self._k[..., : self._length, :]
        self.values = self._v[..., : self._length, :]

    def update(self, key_states: Tensor, value_states: Tensor, *args: Any, **kwargs: Any) -> tuple[Tensor, Tensor]:
        """Append the new states in place (growing the buffer when full); return views of the whole cache."""
        if not self.is_initialized:
            self.lazy_initialization(key_states, value_states)
        n = key_states.shape[-2]
        end = self._length + n
        if end > self._k.shape[-2]:
            capacity = end + max(256, end // 4)
            k, v = self._k.new_empty(self._shape(self._k, capacity)), self._v.new_empty(self._shape(self._v, capacity))
            k[..., : self._length, :] = self._k[..., : self._length, :]
            v[..., : self._length, :] = self._v[..., : self._length, :]
            self._k, self._v = k, v
        self._k[..., self._length : end, :] = key_states
        self._v[..., self._length : end, :] = value_states
        self._length = end
        self._sync()
        return self.keys, self.values

    def get_seq_length(self) -> int:
        """Filled positions."""
        return self._length if self.is_initialized else 0

    def crop(self, tokens_to_remove: int) -> None:
        """Forget the last `-tokens_to_remove` positions (negative, as in transformers), or keep `tokens_to_remove`."""
        if not self.is_initialized:
            return
        keep = self._length + tokens_to_remove if tokens_to_remove < 0 else min(tokens_to_remove, self._length)
        self._length = max(0, keep)
        self._sync()

    def reset(self) -> None:
        """Empty the layer, keeping its buffer."""
        if self.is_initialized:
            self._length = 0
            self._sync()

    def nbytes(self) -> int:
        """Bytes of the filled part (the memory's true footprint, without spare capacity)."""
        if not self.is_initialized:
            return 0
        return self.keys.numel() * self.keys.element_size() + self.values.numel() * self.values.element_size()


def new_cache(num_layers: int) -> DynamicCache:
    """An empty `DynamicCache` of `num_layers` `GrowableLayer`s (the model's attention code sees a stock cache)."""
    cache = DynamicCache()
    cache.layers = [GrowableLayer() for _ in range(num_layers)]
    cache.layer_class_to_replicate = None
    return cache
