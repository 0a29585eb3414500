"""Count why knot trials failed, from the judge's own readings in `knotlab eval --out` records.

    .venv/bin/python scripts/failure_causes.py data/eval/s6_expert_p1_red-blue.json [more.json ...]

The classes and the event readings are `knotlab.failures`' (the judge's three readings: never
held, lost freed, lost in the tug, end artifact, judge-made, other). Beside the classes, from the
sim's events: "action-2 grasp missed", the trials (failed or not) in which the right hand let go
of its rope in action 2 and made no grasp after it ("-" where no record has such a grasp); for the
bowknot "wrong strand", the trials whose right took a strand that is not the left tail; and
"misses recovered", of the trials in which the right closed on nothing and opened again, those in
which it then made a grasp ("r/m"; records written before session 16 have no miss events).

Prints one Markdown row per file.
"""

from __future__ import annotations

import argparse
import json
from collections import Counter
from pathlib import Path

from knotlab.failures import CLASSES, action2_grasp, cause, recovery, wrong_strand

__all__ = ["CLASSES", "action2_grasp", "cause", "recovery", "wrong_strand"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("records", nargs="+", type=Path, help="JSON lists written by knotlab eval --out")
    args = ap.parse_args()
    loaded = []
    for path in args.records:  # every file read before anything is printed
        try:
            records = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise SystemExit(f"{path}: not a readable eval record file ({exc})") from exc
        if not isinstance(records, list):
            raise SystemExit(f"{path}: expected a JSON list of trial records (knotlab eval --out)")
        loaded.append((path, records))
    print(
        "| records | knotted | "
        + " | ".join(CLASSES)
        + " | action-2 grasp missed | wrong strand | misses recovered |"
    )
    print("| --- | --- | " + " | ".join("---" for _ in CLASSES) + " | --- | --- | --- |")
    for path, records in loaded:
        wins = sum(bool(r.get("success")) for r in records)
        counts = Counter(cause(r) for r in records if not r.get("success"))
        cells = " | ".join(str(counts.get(c, 0)) for c in CLASSES)
        grasps = [action2_grasp(r) for r in records]
        missed = "-" if all(g is None for g in grasps) else str(grasps.count("missed"))
        wrong = [wrong_strand(r) for r in records]
        wrong_cell = "-" if all(w is None for w in wrong) else str(sum(bool(w) for w in wrong))
        rec = [recovery(r) for r in records]
        tried = sum(r is not None for r in rec)
        rec_cell = "-" if not any(r.get("events") for r in records) else f"{rec.count('recovered')}/{tried}"
        print(f"| {path.name} | {wins}/{len(records)} | {cells} | {missed} | {wrong_cell} | {rec_cell} |")


if __name__ == "__main__":
    main()
