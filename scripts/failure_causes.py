"""Count why knot trials failed, from the judge's own readings in `knotlab eval --out` records.

    .venv/bin/python scripts/failure_causes.py data/eval/s6_expert_p1_red-blue.json [more.json ...]

The judge reads the rope three times (docs/judge.md): as the hands hold it, freed before the tug,
after the tug. Each failed trial is put in the first class that fits:

- never held: the rope did not read trefoil (the bowknot: slipped from both ends, two bights) as
  the hands held it (no knot made, or lost before the judge began);
- lost freed: trefoil (two bights) held, not freed (lost in the judge's release, or another knot
  made there);
- lost in the tug: trefoil (two bights) freed, not after the tug;
- end artifact / judge-made: the judge's own refusals (``knot_found``);
- other: anything else (an error, an unreadable rope).

Beside the classes, from the sim's events (records written since session 7 keep them): "action-2
grasp missed", the trials (failed or not) in which the right hand let go of its rope in action 2
and made no grasp after it, the paper's main failure ("-" where no record has such a grasp: no
events recorded, or session 8's overhand, whose right keeps the rope it holds from the start; the
bowknot's right holds nothing before action 2, so there a missed grasp is no grasp made in it);
and for the bowknot "wrong strand", the trials in which the right's action-2 grasp took a link
that is not the left tail's (``motions.BOW_TAIL_LINKS``): the right tail's bight, its own turn;
and "misses recovered", of the trials in which the right closed on nothing and opened again (the
world's ``grasp missed`` event, written since session 16, for every policy), those in which it then
made a grasp ("r/m").

Prints one Markdown row per file.
"""

from __future__ import annotations

import argparse
import json
from collections import Counter
from pathlib import Path

CLASSES = ("never held", "lost freed", "lost in the tug", "end artifact", "judge-made", "other")


def cause(record: dict) -> str:
    """The failure class of one failed trial record (see the module docstring)."""
    judge = record.get("judge") or {}
    found = judge.get("knot_found", "")
    if found == "end-artifact":
        return "end artifact"
    if found == "judge-made":
        return "judge-made"
    inv = judge.get("invariants") or {}
    if (record.get("spec") or {}).get("knot") == "bowknot":
        readings = [(inv.get(k) or {}).get("bights") for k in ("held", "before_tug", "after_tug")]
        if record.get("error") or readings[0] is None:
            return "other"
        for name, bights in zip(("never held", "lost freed", "lost in the tug"), readings, strict=True):
            if len(bights or []) < 2:
                return name
        return "other"
    held = (inv.get("held") or {}).get("knot")
    before = (inv.get("before_tug") or {}).get("knot")
    after = (inv.get("after_tug") or {}).get("knot")
    if record.get("error") or held is None:
        return "other"
    if held != "trefoil":
        return "never held"
    if before != "trefoil":
        return "lost freed"
    if after != "trefoil":
        return "lost in the tug"
    return "other"


def action2_grasp(record: dict) -> str | None:
    """'made', 'missed' or None for one record: None when no events were recorded, action 2 never
    began or the right never let go of its rope in it (the shipped overhand: nothing to grasp)."""
    events = record.get("events")
    if not events:
        return None
    began = [e["step"] for e in events if e["kind"] == "phase" and e["name"] == "action2"]
    if not began:
        return None

    def right_grasps(name: str) -> list[dict]:
        return [
            e
            for e in events
            if e["kind"] == "grasp"
            and e["name"] == name
            and e["detail"].get("side") == "right"
            and e["step"] >= began[0]
        ]

    bow = (record.get("spec") or {}).get("knot") == "bowknot"
    if not bow and not right_grasps("released"):
        return None  # the right kept the rope it held from the start: no grasp in action 2
    made = right_grasps("made")
    return "made" if made else "missed"


def wrong_strand(record: dict) -> bool | None:
    """For a bowknot record with events: whether a grasp of the right in action 2 took a link that
    is not the left tail's; None for other records."""
    from knotlab.policy.motions import BOW_TAIL_LINKS

    events = record.get("events")
    if (record.get("spec") or {}).get("knot") != "bowknot" or not events:
        return None
    began = [e["step"] for e in events if e["kind"] == "phase" and e["name"] == "action2"]
    return (
        any(
            e["kind"] == "grasp"
            and e["name"] == "made"
            and e["detail"].get("side") == "right"
            and e["step"] >= began[0]
            and e["detail"].get("link", 0) >= BOW_TAIL_LINKS[1]
            for e in events
        )
        if began
        else None
    )


def recovery(record: dict) -> str | None:
    """'recovered' when the right missed a grasp (closed on nothing and opened again) and made one
    after it, 'unrecovered' when it made none after its last miss, None without a miss or events."""
    events = [
        e for e in record.get("events") or [] if e["kind"] == "grasp" and e["detail"].get("side") == "right"
    ]
    misses = [e["step"] for e in events if e["name"] == "missed"]
    if not misses:
        return None
    made = any(e["name"] == "made" and e["step"] >= misses[0] for e in events)
    return "recovered" if made else "unrecovered"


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
