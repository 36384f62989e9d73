"""The table of fine_tune.log's results beside the committed b6f464e rerun's figures.

    python3 archive/measurements-2026/baseline-start/start_table.py \
        archive/measurements-2026/baseline-start/fine_tune.log > table.md
"""

import json
import sys

#: The b6f464e rerun (docs/results/paper, first seed): AP@0.5, blind-ego AP@0.5 (%), and the
#: share bias β after its fine-tuning (archive/measurements-2026/paper-rerun-b6f464e).
BEFORE = {
    "when2com": (8.54, 0.00, -6.31),
    "v2vnet": (8.50, 0.00, -7.44),
    "v2xvit": (8.93, 0.00, -2.94),
    "disconet": (8.46, 0.02, -1.43),
}

with open(sys.argv[1]) as log:
    rows = [json.loads(line) for line in log if line.startswith('{"method"')]
print(
    "| method | AP@0.5 [95 % CI] | blind-ego AP@0.5 | recall own / neighbour-only | β after "
    "| fine-tuning s | before (b6f464e rerun): AP@0.5 / blind / β |"
)
print("|---|---|---:|---|---:|---:|---|")
for row in rows:
    extras, before = row["extras"], BEFORE[row["method"]]
    print(
        f"| {row['method']} | {100 * row['ap50']:.2f} [{100 * extras['ap50_low']:.2f}, "
        f"{100 * extras['ap50_high']:.2f}] | {100 * row['blind_ap50']:.2f} | "
        f"{100 * extras['recall_own']:.1f} / {100 * extras['recall_neighbour_only']:.1f} % | "
        f"{row['trust'][0][0]:+.2f} | {sum(row['train_s'].values()):.0f} | "
        f"{before[0]:.2f} / {before[1]:.2f} / {before[2]:+.2f} |"
    )
