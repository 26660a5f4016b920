"""Torch datasets over stored samples: `samples` (the reader protocol, the filtered table, memory slices,
`make_dataloader`), `coordinate` (coordinate-answer samples), `action` (discrete-action samples), `imitation`
(behaviour-cloning and DAgger samples with an episode-grouped sampler)."""
