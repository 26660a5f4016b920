"""The ablation table (issue 9 item 6) from DIR/*/eval_a1/metrics.json, as markdown: `hiermem_ablation_table.py DIR`."""
import json
import sys
from pathlib import Path

ROWS = [
    ("no_memory", "no memory (current frame only)", "policy.window=0 policy.long_term=0"),
    ("short_only", "short-term only (W=4)", "policy.long_term=0"),
    ("hm", "HM (W=4, M=8 slots), no TSE", "policy.temporal_embedding=false policy.segment_embedding=false"),
    ("hm_tse", "HM + TSE (the recipe's default)", "(none)"),
    ("wm_2_16", "HM + TSE, W=2, M=16", "policy.window=2 policy.long_term=16"),
    ("no_agg", "HM + TSE, no aggregation (N/A)", "policy.aggregator=none"),
    ("no_cv", "HM + TSE, VLMB data without cross-validation", "data.cross_validate=false"),
]
root = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(".")


def last_val_loss(run: Path) -> str:
    """The run's last held-out loss (metrics.jsonl), or '-'."""
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines() if "val_loss" in line] \
        if (run / "metrics.jsonl").is_file() else []
    return f"{rows[-1]['val_loss']:.3f}" if rows else "-"


def stop_threshold(evaluation: Path) -> str:
    """The evaluation's calibrated stop threshold (its run.json's agent options), or 'argmax'."""
    run = evaluation / "run.json"
    options = json.loads(run.read_text()).get("options", {}) if run.is_file() else {}
    return options.get("stop_threshold", "argmax")


print("| setting | SR [95%] | SPL [95%] | oracle SR | stop threshold | held-out loss | `--set` |")
print("| --- | --- | --- | --- | --- | --- | --- |")
for name, label, sets in ROWS:
    m = root / name / "eval_a1" / "metrics.json"
    if not m.is_file():
        print(f"| {label} | (not run) | | | | | `{sets}` |")
        continue
    d = json.loads(m.read_text())
    lo, hi = d["success_rate_ci95"]
    slo, shi = d["spl_ci95"]
    print(f"| {label} | {d['success_rate']:.3f} [{lo:.3f}, {hi:.3f}] | {d['spl']:.3f} [{slo:.3f}, {shi:.3f}] "
          f"| {d['oracle_success_rate']:.3f} | {stop_threshold(m.parent)} | {last_val_loss(root / name)} | `{sets}` |")
