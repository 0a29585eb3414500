"""Success statistics like the paper's tables: counts, rates and Wilson 95% intervals per condition.

Input is :meth:`ResultsStore.condition_counts` (one row per policy (and model) x knot x rope x
pattern; a learned policy's rows are labelled with their checkpoint, ``cae-lstm (exp1)``). Only
judged trials count towards a rate; trials that could not be run (lost service, timeout) are
reported beside it as errors, never as failures, and pending ones as pending.

Two layouts, as in the paper (``../shared/PAPER.md``):
- Table II: knot (bowknot, overhand pattern 1) across, policy x rope down;
- Table III: overhand pattern (1, 2, 3) across, policy x rope down.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

from knotlab.evaluate import wilson_interval


@dataclass(frozen=True)
class Cell:
    """One condition's outcome."""

    policy: str
    knot: str
    rope: str
    pattern: int | None
    judged: int
    successes: int
    errors: int
    pending: int
    model: str = ""

    @property
    def label(self) -> str:
        """The policy as the tables show it: with its model when it has one."""
        return f"{self.policy} ({self.model})" if self.model else self.policy

    @property
    def rate(self) -> float | None:
        return self.successes / self.judged if self.judged else None

    @property
    def interval(self) -> tuple[float, float]:
        return wilson_interval(self.successes, self.judged)

    def to_dict(self) -> dict[str, Any]:
        low, high = self.interval
        return {**asdict(self), "rate": self.rate, "ci95": [round(low, 4), round(high, 4)]}

    def text(self) -> str:
        """``95.0% (19/20) [75.1-99.1]``, plus errors and pending when there are any."""
        if not self.judged:
            out = "-"
        else:
            low, high = self.interval
            out = f"{100 * self.successes / self.judged:.1f}% ({self.successes}/{self.judged}) [{100 * low:.1f}-{100 * high:.1f}]"
        extra = [f"{n} {what}" for n, what in ((self.errors, "errors"), (self.pending, "pending")) if n]
        return out + (f", {', '.join(extra)}" if extra else "")


def cells(rows: list[dict[str, Any]]) -> list[Cell]:
    return [
        Cell(
            policy=r["policy"],
            knot=r["knot"],
            rope=r["rope"],
            pattern=r["pattern"],
            judged=int(r["judged"] or 0),
            successes=int(r["successes"] or 0),
            errors=int(r["errors"] or 0),
            pending=int(r["pending"] or 0),
            model=str(r.get("model") or ""),
        )
        for r in rows
    ]


TABLE_II_COLUMNS = (("bowknot", None), ("overhand", 1))
TABLE_III_COLUMNS = (("overhand", 1), ("overhand", 2), ("overhand", 3))


TABLES = (
    ("table_ii", "Table II: knot (overhand: pattern 1)", TABLE_II_COLUMNS),
    ("table_iii", "Table III: overhand knot by pattern", TABLE_III_COLUMNS),
)


def _layout(
    found: list[Cell], columns: tuple[tuple[str, int | None], ...]
) -> list[tuple[str, str, list[Cell | None]]]:
    """(policy label, rope, the cell of each column or None) for every policy x rope that has a column."""
    by_key = {(c.label, c.rope, c.knot, c.pattern): c for c in found}
    keys = sorted({(c.label, c.rope) for c in found if (c.knot, c.pattern) in columns})
    return [(policy, rope, [by_key.get((policy, rope, *col)) for col in columns]) for policy, rope in keys]


def _table(found: list[Cell], columns: tuple[tuple[str, int | None], ...]) -> dict[str, Any]:
    names = [_column_name(*col) for col in columns]
    rows = [
        {
            "policy": policy,
            "rope": rope,
            **{n: c.to_dict() if c else None for n, c in zip(names, got, strict=True)},
        }
        for policy, rope, got in _layout(found, columns)
    ]
    return {"columns": names, "rows": rows}


def _column_name(knot: str, pattern: int | None) -> str:
    return knot if pattern is None else f"{knot} pattern {pattern}"


def summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Every condition, and the paper's two tables (conditions they do not have stay in the list)."""
    found = cells(rows)
    return {
        "conditions": [c.to_dict() for c in found],
        **{key: _table(found, columns) for key, _, columns in TABLES},
        "totals": {
            "judged": sum(c.judged for c in found),
            "successes": sum(c.successes for c in found),
            "errors": sum(c.errors for c in found),
            "pending": sum(c.pending for c in found),
        },
    }


def markdown(rows: list[dict[str, Any]]) -> str:
    """The two tables and the full condition list as Markdown, for a terminal or a report."""
    found = cells(rows)
    out: list[str] = []
    for _, title, columns in TABLES:
        layout = _layout(found, columns)
        if not layout:
            continue
        out += [
            f"### {title}",
            "",
            "| policy | rope | " + " | ".join(_column_name(*c) for c in columns) + " |",
            "| --- | --- |" + " --- |" * len(columns),
        ]
        for policy, rope, got in layout:
            out.append(f"| {policy} | {rope} | " + " | ".join(c.text() if c else "" for c in got) + " |")
        out.append("")
    out += [
        "### Every condition",
        "",
        "| policy | knot | rope | pattern | success, 95% interval |",
        "| --- | --- | --- | --- | --- |",
    ]
    for c in found:
        out.append(
            f"| {c.label} | {c.knot} | {c.rope} | {c.pattern if c.pattern is not None else '-'} | {c.text()} |"
        )
    if not found:
        out.append("| (no trials yet) | | | | |")
    return "\n".join(out) + "\n"
