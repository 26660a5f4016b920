"""Move-to-Anything's hierarchical-memory policy on stock LLaVA-OneVision (§4).

configuration (HierMemConfig) · layout (which frame goes where) · processing (prompt, frames,
collator) · modeling (HierMemPolicy: loss, parameter groups, trainable weights) · streaming
(HierMemState: sliding window, cached features and prefix) · checkpoint (save/load) · tiny (offline
tokenizer, miniature configs) · architectures (the published 0.5B / 7B shapes on the meta device).

Nothing here is imported by `navmem` at start-up; import the submodule you need.
"""
