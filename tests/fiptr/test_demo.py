"""fiptr demo, the README's main job, end to end with a few training steps."""

import json

from fiptr.cli import main


def test_demo_writes_every_result_and_says_what_they_mean(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--workers", "1", "--steps", "3"]) == 0
    printed = capsys.readouterr().out
    for name in ("static", "constant-velocity", "occupancy-velocity", "fiptr"):
        result = json.loads((out / f"eval_{name}.json").read_text())
        assert result["samples"] > 0 and 0 <= result["vpq_far"] <= 1
    fiptr = json.loads((out / "eval_fiptr.json").read_text())
    records = [json.loads(line) for line in (out / "fiptr" / "metrics.jsonl").read_text().splitlines()]
    assert max(r["step"] for r in records) == 3
    assert (out / "sample.png").exists() and list(out.glob("eval_fiptr_sample*.png"))
    assert "oracle-bev track" in printed and "What the numbers mean" in printed
    assert fiptr["predictor"].endswith("checkpoint.pt")
