"""`knotlab eval --inproc` and `knotlab collect` as a user runs them (short trials: plumbing, still judged)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from knotlab.evaluate import wilson_interval
from knotlab.recorder.dataset import Dataset
from knotlab.recorder.episode import EpisodeReader

KNOTLAB = str(Path(sys.executable).parent / "knotlab")


def knotlab(*args: str, timeout: int = 300) -> subprocess.CompletedProcess:
    return subprocess.run([KNOTLAB, *args], capture_output=True, text=True, timeout=timeout)


def test_wilson_interval() -> None:
    lo, hi = wilson_interval(19, 20)
    assert round(lo, 3) == 0.764 and round(hi, 3) == 0.991
    assert wilson_interval(0, 0) == (0.0, 1.0)
    assert wilson_interval(0, 20)[0] == 0.0 and wilson_interval(20, 20)[1] == 1.0


def test_eval_writes_records_resumes_and_workers_agree(tmp_path: Path) -> None:
    out = tmp_path / "results.json"
    common = [
        "eval",
        "--inproc",
        "--policy",
        "handcrafted",
        "--knot",
        "overhand",
        "--pattern",
        "2",
        "--rope",
        "white",
        "--seed",
        "100",
        "--max-steps",
        "3",
    ]
    first = knotlab(*common, "--trials", "2", "--out", str(out))
    assert first.returncode == 0, first.stderr
    assert "handcrafted" in first.stdout and "(0/2)" in first.stdout  # three steps tie no knot
    records = json.loads(out.read_text())
    assert [r["seed"] for r in records] == [100, 101]
    for r in records:
        assert {"spec", "seed", "success", "judge", "steps", "wall_s"} <= set(r)
        assert r["steps"] == 3 and r["success"] is False and r["spec"]["rope"] == "white"
        assert r["judge"]["knot_found"] == "none"
        # the sim's events travel with the record (the failure causes are counted from them)
        assert [e["name"] for e in r["events"] if e["kind"] == "phase"][:1] == ["initial"]
    # resume: the two recorded seeds are kept as they are, only seed 102 runs
    again = knotlab(*common, "--trials", "3", "--out", str(out))
    assert again.returncode == 0, again.stderr
    resumed = json.loads(out.read_text())
    assert resumed[:2] == records and [r["seed"] for r in resumed] == [100, 101, 102]
    # two worker processes give the same trials as one
    par = tmp_path / "par.json"
    two = knotlab(*common, "--trials", "3", "--workers", "2", "--out", str(par))
    assert two.returncode == 0, two.stderr
    strip = [{k: v for k, v in r.items() if k != "wall_s"} for r in json.loads(par.read_text())]
    assert strip == [{k: v for k, v in r.items() if k != "wall_s"} for r in resumed]


def test_eval_refuses_bad_input_with_a_clear_message(tmp_path: Path) -> None:
    bow = knotlab("eval", "--inproc", "--knot", "bowknot", "--pattern", "2", "--trials", "1")
    assert bow.returncode == 2 and "pattern" in bow.stderr
    unknown = knotlab("eval", "--inproc", "--policy", "magic", "--trials", "1", "--max-steps", "1")
    assert unknown.returncode == 2 and "unknown policy" in unknown.stderr
    junk = tmp_path / "junk.json"
    junk.write_text("{not json")
    bad_out = knotlab(
        "eval", "--inproc", "--policy", "handcrafted", "--trials", "1", "--max-steps", "1", "--out", str(junk)
    )
    assert bad_out.returncode == 2 and "junk.json" in bad_out.stderr
    # resuming a file of another cell: refused, naming the field, the file left as it was
    other = tmp_path / "other.json"
    record = {
        "seed": 100,
        "success": True,
        "spec": {"knot": "overhand", "pattern": 1, "policy": "handcrafted"},
    }
    other.write_text(json.dumps([record]))
    args = [
        "eval",
        "--inproc",
        "--policy",
        "handcrafted",
        "--pattern",
        "2",
        "--trials",
        "1",
        "--max-steps",
        "1",
    ]
    mixed = knotlab(*args, "--out", str(other))
    assert mixed.returncode == 2 and "pattern=1" in mixed.stderr and "pattern=2" in mixed.stderr
    assert json.loads(other.read_text()) == [record]
    assert junk.read_text() == "{not json"  # nothing lost
    no_inproc = knotlab("eval", "--trials", "1")
    assert no_inproc.returncode == 2 and "--inproc" in no_inproc.stderr


def test_collect_records_episodes_and_appends(tmp_path: Path) -> None:
    out = tmp_path / "demos"
    args = [
        "collect",
        "--policy",
        "handcrafted",
        "--knot",
        "bowknot",
        "--trials",
        "2",
        "--keep",
        "all",
        "--max-steps",
        "3",
        "--out",
        str(out),
    ]
    first = knotlab(*args)
    assert first.returncode == 0, first.stderr
    report = json.loads(first.stdout)
    assert report["kept"] == 2 and report["attempts"] == 2
    second = knotlab(*args)
    assert second.returncode == 0, second.stderr
    dataset = Dataset.scan(out)
    assert len(dataset) == 4
    seeds = sorted(e.spec["seed"] for e in dataset)
    assert seeds == [20000, 20001, 20002, 20003]  # appended with new seeds, nothing overwritten
    with EpisodeReader(dataset.path(next(iter(dataset)))) as reader:
        assert reader.status == "complete" and reader.spec.knot == "bowknot"
        assert reader.result is not None and reader.result.steps == 3
        steps = list(reader.steps())
        assert len(steps) == 4 and steps[0].image.shape == (128, 128, 3)
    assert not (out / ".staging").exists()


def test_collect_keeps_only_successes_by_default(tmp_path: Path) -> None:
    # three-step trials never succeed: nothing is kept and the command says so
    res = knotlab(
        "collect",
        "--policy",
        "handcrafted",
        "--trials",
        "1",
        "--max-attempts",
        "2",
        "--max-steps",
        "3",
        "--out",
        str(tmp_path / "d"),
    )
    assert res.returncode == 1 and "kept 0 of 1 after 2 attempts" in res.stderr
    assert len(Dataset.scan(tmp_path / "d")) == 0
    low = knotlab("collect", "--policy", "handcrafted", "--seed", "100", "--out", str(tmp_path / "e"))
    assert low.returncode == 2 and "20000" in low.stderr
