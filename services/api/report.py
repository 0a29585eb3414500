"""``knotlab report``: the paper's tables, beside its numbers, from what the controller stored.

    knotlab report --out reports/today

Reads the controller's store (``KNOTLAB_DATA/controller.sqlite3``) and the trials' recordings
(``KNOTLAB_DATA/episodes``) with the stack stopped, and writes into ``--out``:

- ``report.html``: self-contained (figures as PNG data URIs, no script, no external style);
- ``report.md`` and its figures in ``report_files/``;
- ``report.json``: every number of both, for tools.

What it holds: the success tables (the paper's Tables II and III, our rows beside the paper's, each
rate with its Wilson 95% interval); the failure causes of every condition, counted from the judge's
readings and the sim's events (``knotlab.failures``: never held, lost in the tug, ..., missed
grasps and their recoveries); the time spent in each phase (sim seconds from the phase events,
wall seconds from the store); and for the learned policy the paper's analysis, the PCA of the
LSTM's hidden states (``knotlab.policy.hidden_pca``: the trajectories, and the averaged states by
knot, pattern and rope, as the paper's figures 4-7). A store with a single run of two trials is
enough; what the data cannot show (no recordings, no learned trials) is said, not drawn.
"""

from __future__ import annotations

import base64
import html
import json
import time
from collections import Counter, defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from knotlab.evaluate import wilson_interval
from knotlab.failures import CLASSES, action2_grasp, cause, recovery, wrong_strand

from .stats import TABLE_II_COLUMNS, TABLE_III_COLUMNS, Cell, cells

STORE_FILE = "controller.sqlite3"
UNMARKED = "acting (unmarked)"

#: the paper's results (PAPER.md, "Results to beat"): per table, (row label, rope) -> the
#: (successes, trials) of each column
PAPER_TABLE_II: dict[tuple[str, str], list[tuple[int, int]]] = {
    ("paper CAE-LSTM", "red-blue"): [(19, 20), (19, 20)],
    ("paper CAE-LSTM", "white"): [(18, 20), (17, 20)],
}
PAPER_TABLE_III: dict[tuple[str, str], list[tuple[int, int]]] = {
    ("paper hand-crafted", "red-blue"): [(15, 63), (15, 49), (15, 40)],
    ("paper CAE-LSTM", "red-blue"): [(19, 20), (19, 20), (20, 20)],
    ("paper CAE-LSTM", "white"): [(18, 20), (18, 20), (17, 20)],
}


class ReportError(ValueError):
    """The report cannot be made; the message names what is missing."""


@dataclass
class TrialRecord:
    """One ended trial as the report reads it: a ``knotlab.failures`` record plus its timing."""

    condition: tuple[str, str, str, int | None]  # (policy label, knot, rope, pattern)
    record: dict[str, Any]
    wall_s: float | None
    recording: Path | None
    phases_s: dict[str, float] = field(default_factory=dict)


def _label(policy: str, model: str) -> str:
    return f"{policy} ({model})" if model else policy


def _condition_name(cond: tuple[str, str, str, int | None]) -> str:
    policy, knot, rope, pattern = cond
    return f"{policy}, {knot}{f' p{pattern}' if pattern else ''}, {rope}"


def phase_times(events: list[dict[str, Any]]) -> dict[str, float]:
    """Sim seconds spent in each phase, from the phase events up to the judge's (a phase marked
    twice adds up). A policy that marks no phases (the learned one: its commands say none) has
    its whole time before the judge under "acting (unmarked)"."""
    marks = [(e["sim_time_s"], e["name"]) for e in events if e["kind"] == "phase"]
    out: dict[str, float] = defaultdict(float)
    for (t0, name), (t1, _) in zip(marks, marks[1:], strict=False):
        if name != "judge":
            out[name] += max(0.0, t1 - t0)
    if set(out) == {"initial"}:
        return {UNMARKED: out["initial"]}
    return dict(out)


def load_trials(data: Path) -> tuple[list[dict[str, Any]], list[dict[str, Any]], list[TrialRecord]]:
    """(the store's condition counts, its runs, every ended trial with its record)."""
    from knotlab.api.store import ResultsStore
    from knotlab.recorder.episode import CorruptEpisodeError, EpisodeReader

    path = data / STORE_FILE
    if not path.is_file():
        raise ReportError(
            f"no controller store at {path}: KNOTLAB_DATA must be the folder the stack ran with "
            "(knotlab up, then POST /runs)"
        )
    store = ResultsStore(path)
    try:
        counts, runs = store.condition_counts(), store.runs()
        trials: list[TrialRecord] = []
        for run in runs:
            cond = (_label(run["policy"], run["model"]), run["knot"], run["rope"], run["pattern"])
            results = store.results(run["run_id"])
            for row in store.trials(run["run_id"]):
                if row.state not in ("done", "error"):
                    continue
                result = results.get(row.trial_id, {})
                record: dict[str, Any] = {
                    "spec": {**run["spec"], "seed": row.seed},
                    "success": bool(row.success),
                    "error": row.error or "",
                    "judge": {
                        "knot_found": row.knot_found or "",
                        "reason": row.reason or "",
                        "invariants": result.get("invariants") or {},
                    },
                    "events": [],
                }
                recording = data / "episodes" / row.recording if row.recording else None
                if recording is not None and recording.is_file():
                    try:
                        with EpisodeReader(recording) as reader:
                            record["events"] = [
                                {
                                    "step": e.step,
                                    "kind": e.kind,
                                    "name": e.name,
                                    "sim_time_s": e.sim_time_s,
                                    "detail": dict(e.detail),
                                }
                                for e in reader.events()
                            ]
                    except CorruptEpisodeError:
                        recording = None
                else:
                    recording = None
                wall = row.finished_s - row.started_s if row.finished_s and row.started_s else None
                trials.append(TrialRecord(cond, record, wall, recording, phase_times(record["events"])))
    finally:
        store.close()
    return counts, runs, trials


# ------------------------------------------------------------------ the numbers
def _cell_text(k: int, n: int) -> str:
    low, high = wilson_interval(k, n)
    return f"{100 * k / n:.1f}% ({k}/{n}) [{100 * low:.1f}-{100 * high:.1f}]" if n else "-"


def success_tables(found: list[Cell]) -> list[dict[str, Any]]:
    """The paper's two tables with our rows beside its own: each row (label, rope, cells)."""
    out = []
    for title, columns, paper in (
        ("Table II: knot (overhand: pattern 1)", TABLE_II_COLUMNS, PAPER_TABLE_II),
        ("Table III: overhand knot by pattern", TABLE_III_COLUMNS, PAPER_TABLE_III),
    ):
        by_key = {(c.label, c.rope, c.knot, c.pattern): c for c in found}
        ours = sorted({(c.label, c.rope) for c in found if (c.knot, c.pattern) in columns})
        rows = [
            {"label": label, "rope": rope, "paper": True, "cells": [list(kn) for kn in got]}
            for (label, rope), got in paper.items()
        ]
        for label, rope in ours:
            got = [by_key.get((label, rope, *col)) for col in columns]
            rows.append(
                {
                    "label": label,
                    "rope": rope,
                    "paper": False,
                    "cells": [[c.successes, c.judged] if c and c.judged else None for c in got],
                }
            )
        names = [knot if pattern is None else f"{knot} p{pattern}" for knot, pattern in columns]
        out.append({"title": title, "columns": names, "rows": rows})
    return out


def failure_table(trials: list[TrialRecord]) -> list[dict[str, Any]]:
    """Per condition: trials, knotted, each failure class, and the event readings."""
    grouped: dict[tuple, list[TrialRecord]] = defaultdict(list)
    for t in trials:
        grouped[t.condition].append(t)
    rows = []
    for cond in sorted(grouped, key=_condition_name):
        records = [t.record for t in grouped[cond]]
        judged = [r for r in records if not r["error"]]
        classes = Counter(cause(r) for r in judged if not r["success"])
        grasps = [action2_grasp(r) for r in records]
        wrong = [wrong_strand(r) for r in records]
        rec = [recovery(r) for r in records]
        with_events = any(r["events"] for r in records)
        rows.append(
            {
                "condition": _condition_name(cond),
                "trials": len(records),
                "errors": len(records) - len(judged),
                "knotted": sum(r["success"] for r in judged),
                **{c: classes.get(c, 0) for c in CLASSES},
                "action-2 grasp missed": (
                    grasps.count("missed") if any(g is not None for g in grasps) else None
                ),
                "wrong strand": sum(bool(w) for w in wrong) if any(w is not None for w in wrong) else None,
                "misses recovered": (
                    f"{rec.count('recovered')}/{sum(r is not None for r in rec)}" if with_events else None
                ),
            }
        )
    return rows


def timing_table(trials: list[TrialRecord]) -> tuple[list[str], list[dict[str, Any]]]:
    """(the phases seen, per condition the mean sim seconds in each phase and the mean wall s)."""
    grouped: dict[tuple, list[TrialRecord]] = defaultdict(list)
    for t in trials:
        grouped[t.condition].append(t)
    order = ["initial", "action1", "action2", "action3", UNMARKED]
    seen = {p for t in trials for p in t.phases_s}
    phases = [p for p in order if p in seen] + sorted(seen - set(order))
    rows = []
    for cond in sorted(grouped, key=_condition_name):
        group = grouped[cond]
        walls = [t.wall_s for t in group if t.wall_s is not None]
        timed = [t for t in group if t.phases_s]
        rows.append(
            {
                "condition": _condition_name(cond),
                "trials": len(group),
                "with_phases": len(timed),
                **{
                    p: (sum(t.phases_s.get(p, 0.0) for t in timed) / len(timed) if timed else None)
                    for p in phases
                },
                "wall_s": sum(walls) / len(walls) if walls else None,
            }
        )
    return phases, rows


# ------------------------------------------------------------------ figures
def _success_figure(path: Path, tables: list[dict[str, Any]]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(tables), figsize=(6.2 * len(tables), 4.8), squeeze=False)
    for ax, table in zip(axes[0], tables, strict=True):
        rows = table["rows"]
        width = 0.8 / max(1, len(rows))
        for i, row in enumerate(rows):
            xs, ys, lo, hi = [], [], [], []
            for j, kn in enumerate(row["cells"]):
                if kn is None or not kn[1]:
                    continue
                k, n = kn
                low, high = wilson_interval(k, n)
                xs.append(j - 0.4 + width * (i + 0.5))
                ys.append(100 * k / n)
                lo.append(100 * (k / n - low))
                hi.append(100 * (high - k / n))
            if xs:
                ax.bar(
                    xs,
                    ys,
                    width * 0.9,
                    yerr=[lo, hi],
                    capsize=2,
                    hatch="//" if row["paper"] else None,
                    alpha=0.55 if row["paper"] else 0.9,
                    label=f"{row['label']}, {row['rope']}",
                )
        ax.set_xticks(range(len(table["columns"])), table["columns"])
        ax.set_ylim(0, 105)
        ax.set_ylabel("knotted (%), Wilson 95% interval")
        ax.set_title(table["title"], fontsize=9)
        ax.legend(fontsize=6, loc="upper center", bbox_to_anchor=(0.5, -0.12), ncols=2)
        ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _timing_figure(path: Path, phases: list[str], rows: list[dict[str, Any]]) -> bool:
    timed = [r for r in rows if r["with_phases"]]
    if not timed or not phases:
        return False
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 0.5 + 0.45 * len(timed)))
    left = [0.0] * len(timed)
    for phase in phases:
        widths = [r[phase] or 0.0 for r in timed]
        ax.barh(range(len(timed)), widths, left=left, label=phase)
        left = [a + b for a, b in zip(left, widths, strict=True)]
    ax.set_yticks(range(len(timed)), [r["condition"] for r in timed], fontsize=7)
    ax.set_xlabel("sim seconds (mean per trial)")
    ax.legend(fontsize=7, ncols=len(phases))
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return True


# ------------------------------------------------------------------ writing
def _fmt(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.1f}"
    return str(v)


def _md_table(header: list[str], rows: list[list[Any]]) -> list[str]:
    return [
        "| " + " | ".join(header) + " |",
        "|" + " --- |" * len(header),
        *("| " + " | ".join(_fmt(v) for v in row) + " |" for row in rows),
        "",
    ]


def _html_table(header: list[str], rows: list[list[Any]]) -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "".join(
        "<tr>" + "".join(f"<td>{html.escape(_fmt(v))}</td>" for v in row) + "</tr>" for row in rows
    )
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def build_report(data: Path, out: Path) -> dict[str, Any]:
    """Write report.html, report.md (+ report_files/) and report.json into ``out``; returns the JSON."""
    from knotlab.policy.hidden_pca import AnalysisError, analyse

    counts, runs, trials = load_trials(data)
    if not runs:
        raise ReportError(f"the store at {data / STORE_FILE} holds no runs yet (POST /runs first)")
    found = cells(counts)
    tables = success_tables(found)
    failures = failure_table(trials)
    phases, timing = timing_table(trials)
    files = out / "report_files"
    files.mkdir(parents=True, exist_ok=True)
    figures: list[tuple[str, str, Path]] = []  # (section, caption, file)
    _success_figure(files / "success.png", tables)
    figures.append(
        ("tables", "Knotted trials per condition, ours beside the paper's (hatched)", files / "success.png")
    )
    if _timing_figure(files / "phases.png", phases, timing):
        figures.append(("timing", "Sim seconds per phase, mean per trial", files / "phases.png"))
    learned = [
        t.recording for t in trials if t.recording is not None and t.condition[0].startswith("cae-lstm")
    ]
    pca: dict[str, Any] | None = None
    pca_note = "no learned-policy trial with a recording in the store"
    if learned:
        try:
            pca = analyse(learned, files / "pca")
            figures.append(
                (
                    "pca",
                    "PCA of the LSTM's hidden states (the paper's figures 4-7)",
                    files / "pca" / "pca.png",
                )
            )
        except AnalysisError as exc:
            pca_note = f"no PCA: {exc}"

    summary = {
        "generated": time.strftime("%Y-%m-%d %H:%M:%S %Z"),
        "data": str(data),
        "runs": len(runs),
        "trials_ended": len(trials),
        "with_recordings": sum(t.recording is not None for t in trials),
        "tables": tables,
        "failures": failures,
        "phases": phases,
        "timing": timing,
        "pca": pca,
    }
    (out / "report.json").write_text(json.dumps(summary, indent=1, default=str))

    def table_rows(table: dict[str, Any]) -> list[list[Any]]:
        return [
            [row["label"], row["rope"], *(_cell_text(*kn) if kn else "-" for kn in row["cells"])]
            for row in table["rows"]
        ]

    fail_header = [
        "condition",
        "trials",
        "errors",
        "knotted",
        *CLASSES,
        "action-2 grasp missed",
        "wrong strand",
        "misses recovered",
    ]
    fail_rows = [
        [
            r["condition"],
            r["trials"],
            r["errors"],
            r["knotted"],
            *(r[c] for c in CLASSES),
            r["action-2 grasp missed"],
            r["wrong strand"],
            r["misses recovered"],
        ]
        for r in failures
    ]
    time_header = ["condition", "trials", "with phases", *(f"{p} (s)" for p in phases), "wall per trial (s)"]
    time_rows = [
        [r["condition"], r["trials"], r["with_phases"], *(r[p] for p in phases), r["wall_s"]] for r in timing
    ]
    run_header = ["run", "policy", "model", "knot", "rope", "pattern", "trials", "first seed", "knotted"]
    run_rows = [
        [
            r["run_id"],
            r["policy"],
            r["model"] or "-",
            r["knot"],
            r["rope"],
            r["pattern"],
            r["trials"],
            r["seed"],
            r["successes"],
        ]
        for r in runs
    ]
    intro = (
        f"From {data} ({len(runs)} runs, {len(trials)} ended trials, "
        f"{summary['with_recordings']} with recordings), {summary['generated']}. Each rate: "
        "knotted/judged and its Wilson 95% interval; errors (trials that could not be run) are not failures."
    )

    md = ["# knotlab report", "", intro, "", "## Success, beside the paper", ""]
    for table in tables:
        md += [
            f"### {table['title']}",
            "",
            *_md_table(["policy", "rope", *table["columns"]], table_rows(table)),
        ]
    md += ["## Failure causes", "", *_md_table(fail_header, fail_rows)]
    md += ["## Time per phase", "", *_md_table(time_header, time_rows)]
    md += ["## Hidden states (PCA)", ""]
    if pca:
        md += [
            f"{pca['episodes']} episodes, {pca['steps']} steps; explained variance {pca['explained_variance_ratio']}.",
            "",
        ]
    else:
        md += [pca_note, ""]
    md += ["## Runs", "", *_md_table(run_header, run_rows), "## Figures", ""]
    md += [f"![{caption}]({fig.relative_to(out).as_posix()})" for _, caption, fig in figures]
    (out / "report.md").write_text("\n".join(md) + "\n")

    def img(fig: Path, caption: str) -> str:
        data_uri = base64.b64encode(fig.read_bytes()).decode("ascii")
        return f'<figure><img alt="{html.escape(caption)}" src="data:image/png;base64,{data_uri}"><figcaption>{html.escape(caption)}</figcaption></figure>'

    by_section = defaultdict(list)
    for section, caption, fig in figures:
        by_section[section].append(img(fig, caption))
    parts = [f"<h1>knotlab report</h1><p>{html.escape(intro)}</p><h2>Success, beside the paper</h2>"]
    for table in tables:
        parts.append(
            f"<h3>{html.escape(table['title'])}</h3>"
            + _html_table(["policy", "rope", *table["columns"]], table_rows(table))
        )
    parts += by_section["tables"]
    parts += ["<h2>Failure causes</h2>", _html_table(fail_header, fail_rows)]
    parts += ["<h2>Time per phase</h2>", _html_table(time_header, time_rows), *by_section["timing"]]
    parts.append("<h2>Hidden states (PCA)</h2>")
    parts += by_section["pca"] or [f"<p>{html.escape(pca_note)}</p>"]
    parts += ["<h2>Runs</h2>", _html_table(run_header, run_rows)]
    style = (
        "body{font-family:sans-serif;max-width:1100px;margin:2em auto;color:#222}"
        "table{border-collapse:collapse;margin:.5em 0 1.5em;font-size:13px}"
        "td,th{border:1px solid #bbb;padding:3px 7px;text-align:left}th{background:#eee}"
        "img{max-width:100%}figcaption{font-size:12px;color:#555}"
    )
    page = (
        f'<!doctype html><html lang="en"><head><meta charset="utf-8"><title>knotlab report</title>'
        f"<style>{style}</style></head><body>{''.join(parts)}</body></html>\n"
    )
    (out / "report.html").write_text(page)
    return summary
