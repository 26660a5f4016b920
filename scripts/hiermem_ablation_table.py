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
print("| setting | SR [95%] | SPL | oracle SR | `--set` |")
print("| --- | --- | --- | --- | --- |")
for name, label, sets in ROWS:
    m = root / name / "eval_a1" / "metrics.json"
    if not m.is_file():
        print(f"| {label} | (not run) | | | `{sets}` |")
        continue
    d = json.loads(m.read_text())
    lo, hi = d["success_rate_ci95"]
    print(f"| {label} | {d['success_rate']:.3f} [{lo:.3f}, {hi:.3f}] | {d['spl']:.3f} | {d['oracle_success_rate']:.3f} | `{sets}` |")
