"""Offline loops without the bus: ``knotlab eval --inproc`` and ``knotlab collect``.

Trials run in worker processes (``--workers N``), each with its own World and Policy. A trial
depends only on its spec and seed (the world is rebuilt from them at every reset and the policy is
reset), so N workers give the same records as one. Seeds of a run are ``seed, seed+1, ...``;
demonstration and tuning seeds stay at 20000 and above, clear of every evaluation seed.
"""

from __future__ import annotations

import json
import math
import multiprocessing as mp
import os
import shutil
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from knotlab.messages import TrialSpec

if TYPE_CHECKING:
    from knotlab.policy.base import Perturbation

DEMO_SEED_MIN = 20000


def wilson_interval(successes: int, trials: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval of a success proportion (95% for z = 1.96); (0, 1) for no trials."""
    if trials == 0:
        return 0.0, 1.0
    p = successes / trials
    denom = 1 + z * z / trials
    centre = (p + z * z / (2 * trials)) / denom
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


# ------------------------------------------------------------------ workers
_WORKER: dict[str, Any] = {}


def _init_worker(policy_name: str, model_dir: str | None, perturb: Perturbation | None = None) -> None:
    from knotlab.policy.base import make_policy
    from knotlab.sim.world import World

    _WORKER["world"] = World()
    _WORKER["policy"] = make_policy(policy_name, Path(model_dir) if model_dir else None, perturb)


def _eval_one(spec: TrialSpec) -> dict[str, Any]:
    from knotlab.inproc import TrialRecord, run_trial

    events: list = []
    result = run_trial(_WORKER["world"], _WORKER["policy"], spec, events=events)
    return asdict(TrialRecord.from_result(spec, result, events))


def _collect_one(job: tuple[TrialSpec, str]) -> tuple[int, str, bool]:
    from knotlab.inproc import run_trial
    from knotlab.recorder.episode import EpisodeWriter

    spec, staging = job
    policy = _WORKER["policy"]
    with EpisodeWriter.create(staging, spec.trial_id) as writer:
        writer.model_id = policy.model_id
        result = run_trial(_WORKER["world"], policy, spec, writer)
    return spec.seed, str(writer.path), bool(result.success)


class Runner:
    """Runs jobs in order in this process (``workers`` <= 1) or in a pool of worker processes."""

    def __init__(
        self, policy: str, model_dir: Path | None, workers: int, perturb: Perturbation | None = None
    ):
        from knotlab.policy.base import make_policy

        args = (policy, str(model_dir) if model_dir else None, perturb)
        self._pool = None
        # a bad name or checkpoint fails here, once, not in every worker
        make_policy(policy, model_dir, perturb)
        if workers <= 1:
            _init_worker(*args)
        else:
            # a fresh interpreter per worker: no forked pybullet state
            self._pool = mp.get_context("spawn").Pool(workers, _init_worker, args)

    def map(self, fn: Callable, jobs: list) -> Iterator[Any]:
        """Yield ``fn(job)`` for every job, in job order."""
        if self._pool is None:
            return (fn(job) for job in jobs)
        return self._pool.imap(fn, jobs)

    def __enter__(self) -> Runner:
        return self

    def __exit__(self, *exc: object) -> None:
        if self._pool is not None:
            self._pool.terminate() if exc[0] is not None else self._pool.close()
            self._pool.join()


# ------------------------------------------------------------------ eval
@dataclass
class EvalPlan:
    template: TrialSpec
    trials: int
    seed: int
    policy: str
    model_dir: Path | None = None
    workers: int = 1


def _load_records(out: Path) -> list[dict[str, Any]]:
    if not out.exists():
        return []
    try:
        records = json.loads(out.read_text())
    except ValueError as exc:
        raise ValueError(
            f"{out}: not a knotlab eval JSON list ({exc}); move it away or pick another --out"
        ) from None
    if not isinstance(records, list) or not all(isinstance(r, dict) and "seed" in r for r in records):
        raise ValueError(f"{out}: not a list of trial records; move it away or pick another --out")
    return records


#: what a resumed record must share with the run that resumes it (a record of another cell under
#: the same --out would otherwise be counted as this cell's)
_RESUME_FIELDS = ("knot", "pattern", "rope", "rope_rgb", "rope_params", "policy", "max_steps", "clock")


def _check_resumable(out: Path, records: list[dict[str, Any]], plan: EvalPlan, seeds: list[int]) -> None:
    # as the records hold it: the validated spec through JSON (tuples become lists)
    spec0 = replace(plan.template, trial_id="resume", seed=plan.seed).validated()
    want = json.loads(json.dumps({**asdict(spec0), "policy": plan.policy}))
    for rec in records:
        spec = rec.get("spec") or {}
        if rec["seed"] not in seeds:
            continue
        for field in _RESUME_FIELDS:
            if field in spec and spec[field] != want.get(field):
                raise ValueError(
                    f"{out}: seed {rec['seed']} was recorded with {field}={spec[field]!r}, this run asks "
                    f"{field}={want.get(field)!r}; move it away or pick another --out"
                )


def _save_records(out: Path, records: list[dict[str, Any]]) -> None:
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(out.suffix + ".tmp")
    tmp.write_text(json.dumps(sorted(records, key=lambda r: r["seed"]), indent=1))
    os.replace(tmp, out)  # a killed run leaves the old file or the new one, never half of one


def run_eval(
    plan: EvalPlan, out: Path | None, progress: Callable[[dict[str, Any]], None] = lambda r: None
) -> list[dict[str, Any]]:
    """Run the plan's trials; with ``out``, resume from it (recorded seeds are not run again) and
    rewrite it after every trial. Returns all records of the plan's seeds, sorted by seed."""
    seeds = list(range(plan.seed, plan.seed + plan.trials))
    records = _load_records(out) if out else []
    if out:
        _check_resumable(out, records, plan, seeds)
    done = {r["seed"] for r in records}
    jobs = [
        replace(plan.template, trial_id=f"{plan.policy}-{plan.template.knot}-{s}", seed=s).validated()
        for s in seeds
        if s not in done
    ]
    for rec in records:
        if rec["seed"] in seeds:
            progress(rec)
    if not jobs:
        return sorted((r for r in records if r["seed"] in seeds), key=lambda r: r["seed"])
    with Runner(plan.policy, plan.model_dir, plan.workers) as runner:
        for rec in runner.map(_eval_one, jobs):
            records.append(rec)
            if out:
                _save_records(out, records)
            progress(rec)
    return sorted((r for r in records if r["seed"] in seeds), key=lambda r: r["seed"])


# ------------------------------------------------------------------ collect
@dataclass
class CollectReport:
    kept: int
    attempts: int
    successes: int
    files: list[str]


def run_collect(
    template: TrialSpec,
    policy: str,
    out: Path,
    trials: int,
    keep: str = "success",
    max_attempts: int | None = None,
    seed: int = DEMO_SEED_MIN,
    model_dir: Path | None = None,
    workers: int = 1,
    progress: Callable[[int, bool, bool], None] = lambda s, ok, kept: None,
    perturb: Perturbation | None = None,
) -> CollectReport:
    """Record trials into the dataset folder ``out`` until ``trials`` episodes are kept.

    ``keep`` is ``success`` (the paper kept only successful runs) or ``all``. At most
    ``max_attempts`` trials (default 3x ``trials``) are run, seeds ``seed, seed+1, ...``. A
    non-empty ``out`` is appended to, never overwritten. ``perturb``: the expert's
    demonstrations disturbed on purpose (a missed first grasp, noise on the arm targets).
    """
    from knotlab.recorder.dataset import Dataset

    if keep not in ("success", "all"):
        raise ValueError(f"--keep: expected success or all, got {keep!r}")
    if seed < DEMO_SEED_MIN:
        raise ValueError(
            f"--seed: demonstration seeds start at {DEMO_SEED_MIN}, clear of evaluation seeds; got {seed}"
        )
    max_attempts = max_attempts or 3 * trials
    out.mkdir(parents=True, exist_ok=True)
    dataset = Dataset.scan(out)
    used = {e.spec.get("seed") for e in dataset if e.spec}
    staging = out / ".staging"
    staging.mkdir(exist_ok=True)
    kept, attempts, successes, files = 0, 0, 0, []
    next_seed = seed
    with Runner(policy, model_dir, workers, perturb) as runner:
        while kept < trials and attempts < max_attempts:
            batch = []
            # a batch no larger than what can still be kept, so that no extra trial is wasted
            while len(batch) < min(max(workers, 1), max_attempts - attempts, trials - kept):
                if next_seed not in used:  # appending to a dataset: its seeds are not recorded twice
                    spec = replace(
                        template, trial_id=f"demo-{template.knot}-{next_seed}", seed=next_seed, policy=policy
                    )
                    batch.append((spec.validated(), str(staging)))
                next_seed += 1
            for s, path, ok in runner.map(_collect_one, batch):
                attempts += 1
                successes += int(ok)
                take = kept < trials and (ok or keep == "all")
                if take:
                    entry = dataset.add(path)
                    files.append(entry.file)
                    kept += 1
                Path(path).unlink(missing_ok=True)
                progress(s, ok, take)
    shutil.rmtree(staging, ignore_errors=True)
    return CollectReport(kept, attempts, successes, files)
