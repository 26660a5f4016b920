"""Training: one loop for every policy (`loop.train`), on accelerate.

* `policy`     the contract a trainable policy meets (loss, parameter groups, save/load of trainable
               weights) and the safetensors helpers policies use for it; LoRA injection through peft.
* `config`     `TrainConfig` (optimiser, schedule, loop), the run config, `--set key=value`, hashing.
* `recipe`     `Recipe` (policy builder + config, data builder + config, training config, evaluation)
               and the recipe table; the recipes themselves live in `train/recipes/`, one module each.
* `batches`    the deterministic order of global batches and the data position (epoch, batch offset).
* `checkpoint` atomic, verified, resumable checkpoints under RUN/checkpoints/.
* `report`     RUN/metrics.jsonl, the loss-curve PNG and RUN/report.md.
* `loop`       the loop itself.
"""
