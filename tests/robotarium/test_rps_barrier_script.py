"""eval/robotarium_v2_rps_barrier.py (the V2-certificate comparison of docs/results/robotarium.md):
one whole episode in the simulator V2 under V2's own certificate gives one row with V2's error keys."""

import json

from eval import robotarium_v2_rps_barrier


def test_one_episode_under_v2s_certificate_writes_its_row(exported, rps_v2, tmp_path):
    out = tmp_path / "rows.jsonl"
    assert (
        robotarium_v2_rps_barrier.main(
            ["--export", str(exported), "--episodes", "1", "--seed", "4", "--out", str(out)]
        )
        == 0
    )
    (row,) = [json.loads(line) for line in out.read_text().splitlines()]
    assert row["seed"] == 4 and row["started"] is True and row["success"] in (0.0, 1.0)
    assert set(row["errors"]) == {"robots_outside_boundaries", "robots_too_close", "exceeded_actuator_limits"}
    assert sum(row["errors"].values()) == 0  # V2's certificate keeps the testbed's rules too
