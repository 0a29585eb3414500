"""Why knot trials failed, read from their records: the judge's own readings and the sim's events.

A record is a dict as ``knotlab eval --out`` writes it (``spec``, ``success``, ``error``,
``judge`` with ``knot_found`` and ``invariants``, ``events``); ``knotlab report`` builds the same
from the controller's store and the recordings. The judge reads the rope three times
(docs/judge.md): as the hands hold it, freed before the tug, after the tug. Each failed trial is put
in the first class of :data:`CLASSES` that fits:

- never held: the rope did not read trefoil (the bowknot: slipped from both ends, two bights) as
  the hands held it (no knot made, or lost before the judge began);
- lost freed: trefoil (two bights) held, not freed (lost in the judge's release, or another knot
  made there);
- lost in the tug: trefoil (two bights) freed, not after the tug;
- end artifact / judge-made: the judge's own refusals (``knot_found``);
- other: anything else (an error, an unreadable rope).

From the sim's events: :func:`action2_grasp` (the paper's main failure, a missed grasp in action
2), :func:`wrong_strand` (the bowknot's right on a strand that is not the left tail) and
:func:`recovery` (a miss, the world's ``grasp missed`` event since session 16, then a grasp).
"""

from __future__ import annotations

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
