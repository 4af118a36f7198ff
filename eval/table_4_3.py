"""Thesis Table 4.3 (right half) and Figure 4.3 analogue: zero-/few-shot testing on unseen soccer
team sizes (2v3, 4v3) of the models trained on 2v2, 3v2 and 3v3, from runs on disk.

    magic-mj zeroshot --run runs/ch4/<run>            # 100 batches x 10 episodes, per run
    python eval/table_4_3.py --runs runs/ch4 --out docs/results/table_4_3

Success rate over each run's 1,000 test episodes, mean +- SE over seeds (one seed: +- the SE over
its batches); the thesis's GRF numbers beside. Writes <out>.md, <out>.json and <out>.png.
"""

from __future__ import annotations

import chapter4

THESIS = {  # Table 4.3, GRF success %, from the task set 2v2, 3v2, 3v3
    "MT-TarMAC-IC3Net": {"2v3": (14.58, 2.92), "4v3": (18.85, 9.02)},
    "MT-MAGIC": {"2v3": (34.33, 13.7), "4v3": (17.50, 7.94)},
    "Meta-MAGIC": {"2v3": (25.05, 6.38), "4v3": (23.65, 2.87)},
}


if __name__ == "__main__":
    chapter4.table_main(
        __doc__, "docs/results/table_4_3", "soccer", "zeroshot", "success", THESIS, scale=100, unit="%"
    )
