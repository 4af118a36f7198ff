"""Thesis Table 4.1(b) analogue: multi-task training on the physical soccer task with 2v2, 3v2 and
3v3 (success rate at convergence; MT-TarMAC-IC3Net, MT-MAGIC, Meta-MAGIC), from runs on disk.

    python eval/table_4_1.py --runs runs/ch4 --out docs/results/table_4_1

Runs: `magic-mj train-multitask` with train/{mt-magic,meta-magic,mt-tarmac}-soccer-3set.toml. The
thesis's numbers are Google Research Football's; the MuJoCo robots' soccer is a different game, so
they stand beside ours as the shape to compare, not as a target. Per run and task the best of the
per-epoch curve smoothed over 10 epochs, then mean +- SE over seeds.
"""

from __future__ import annotations

import chapter4

THESIS = {  # Table 4.1(b), GRF success %, mean +- SE over 4 seeds
    "MT-TarMAC-IC3Net": {
        "2v2": (55.48, 6.91),
        "3v2": (91.45, 3.24),
        "3v3": (53.76, 11.40),
        "avg": (66.90, 5.04),
    },
    "MT-MAGIC": {"2v2": (69.78, 7.40), "3v2": (89.66, 4.14), "3v3": (68.71, 14.00), "avg": (76.05, 5.17)},
    "Meta-MAGIC": {"2v2": (63.87, 6.11), "3v2": (92.50, 1.77), "3v3": (78.57, 2.69), "avg": (78.31, 1.47)},
}


if __name__ == "__main__":
    chapter4.table_main(
        __doc__, "docs/results/table_4_1", "soccer", "train", "success", THESIS, scale=100, unit="%"
    )
