"""Training data: the pipelines that make it, the store that keeps it, the loaders that serve it.

- `pipelines/`: one module per pipeline or stage (moveto, enrich, compose, validate, vlmb, frontier,
  lifelong, imitation and bc, dagger, perturbed rollouts and their house cache, primitives); the
  table `pipelines.PIPELINES` names those `navmem generate` runs;
- `generation`: the sharded, resumable, parallel driver that runs a pipeline into a store;
- `store/`: the on-disk dataset (shards, manifest, card) and its reader;
- `loaders/`: torch datasets over stored samples (coordinate answers, actions, imitation);
- `chat`: the client for OpenAI-compatible chat endpoints that enrichment, validation and the
  primitive classifier ask.
"""
