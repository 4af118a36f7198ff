"""Thesis Table 4.4(a) and Figure 4.4(a-b): zero-/few-shot testing on unseen 10x10 predator-prey
team sizes (3 and 8 agents) of the models trained on 4, 5 and 6 agents, from runs on disk.

    magic-mj zeroshot --run runs/ch4/<run>            # 100 batches x 10 episodes, per run
    python eval/table_4_4.py --runs runs/ch4 --out docs/results/table_4_4

Per run the mean steps taken over its 1,000 test episodes (zeroshot.json), then mean +- SE over
seeds (one seed: +- the SE over its 100 batches). Writes <out>.md, <out>.json and <out>.png, the
per-episode curves of Figure 4.4 (Meta-MAGIC keeps its hidden state across a batch's episodes).
"""

from __future__ import annotations

import chapter4

THESIS = {  # Table 4.4(a), steps taken, mean +- SE over 3 seeds
    "MT-TarMAC-IC3Net": {"n3": (15.10, 0.18), "n8": (13.57, 0.14)},
    "MT-MAGIC": {"n3": (13.86, 0.15), "n8": (13.01, 0.15)},
    "Meta-MAGIC": {"n3": (13.74, 0.04), "n8": (13.04, 0.07)},
}


if __name__ == "__main__":
    chapter4.table_main(
        __doc__, "docs/results/table_4_4", "grid-pp-medium", "zeroshot", "steps_taken", THESIS
    )
