"""``knotlab``: the command line root. It composes the rooms; each command imports what it needs lazily.

stdout carries only a command's own output (tables, JSON); logs and the config dump go to stderr.
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Annotated

import typer

app = typer.Typer(
    name="knotlab",
    help="In-air rope knotting with a simulated dual-arm robot: run the stack, inspect it, run trials.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def _settings():
    from knotlab.config import settings_or_exit
    from knotlab.logs import setup_logging

    settings = settings_or_exit()
    setup_logging(settings.log_level, settings.log_format)
    return settings


@app.command()
def up(
    policy: Annotated[int, typer.Option(min=1, help="policy replicas to start")] = 1,
    sim: Annotated[int, typer.Option(min=1, help="sim workers to start")] = 1,
) -> None:
    """Start the local stack (zenoh router + sim, policy, recorder, api) and stop all of it on Ctrl-C."""
    from knotlab.stack import run_stack

    raise typer.Exit(run_stack(_settings(), {"policy": policy, "sim": sim}))


@app.command()
def router() -> None:
    """Run only the zenoh router of a stack, listening on KNOTLAB_ZENOH_LISTEN (used in docker)."""
    import signal
    import threading

    from knotlab.bus import Bus
    from knotlab.logs import get_logger

    settings = _settings()
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    with Bus(settings, service="router", mode="router", connect=[]):
        get_logger("router").info("router listening", endpoints=",".join(settings.zenoh_listen))
        stop.wait()


@app.command()
def status(
    as_json: Annotated[bool, typer.Option("--json", help="one JSON list on stdout")] = False,
    timeout: Annotated[float, typer.Option(min=0.1, help="seconds to wait for answers")] = 1.5,
) -> None:
    """List the live services (from their liveliness tokens) with kind, id, version and load."""
    from knotlab.bus import Bus

    settings = _settings()
    rows = []
    with Bus(settings, service="status") as bus:
        time.sleep(0.2)  # let the session learn the router's routes before asking
        for kind, sid in bus.live_services(timeout_s=timeout):
            infos = list(bus.query_json(bus.keys.service_info(kind, sid), timeout_s=timeout))
            info = infos[0] if infos else {}
            rows.append(
                {
                    "kind": kind,
                    "id": sid,
                    "version": info.get("version", "?"),
                    "load": info.get("load", "?"),
                    "capacity": info.get("capacity", "?"),
                }
            )
    if as_json:
        typer.echo(json.dumps(rows))
        return
    if not rows:
        typer.echo(f"no live services in namespace {settings.ns!r} on {','.join(settings.zenoh_connect)}")
        raise typer.Exit(1)
    for r in rows:
        typer.echo(f"{r['kind']:<9} {r['id']:<32} v{r['version']:<8} load {r['load']}/{r['capacity']}")


@app.command()
def demo(
    policy: Annotated[str, typer.Option(help="the policy the replicas run")] = "expert",
    knot: Annotated[str, typer.Option(help="overhand or bowknot")] = "overhand",
    trials: Annotated[
        int, typer.Option(min=1, help="trials of the run (6: at the expert's 85% about five knots)")
    ] = 6,
    seed: Annotated[int, typer.Option(help="the first trial's scenario seed")] = 100,
    sims: Annotated[int, typer.Option(min=1, help="sim workers (trials run in parallel)")] = 2,
) -> None:
    """The main job on the local stack: bring it up, start a run of knot trials with a REST call
    to the controller, follow it, print the success table and a recorded episode, take it down."""
    import httpx

    from knotlab.stack import Stack

    settings = _settings()
    stack = Stack(settings, {"sim": sims})
    code = 0
    base = f"http://{settings.api_host}:{settings.api_port}"
    headers = {"authorization": f"Bearer {settings.api_token}"} if settings.api_token else {}
    try:
        stack.start()
        if not stack.wait_ready(timeout_s=90):
            typer.echo("the stack did not come up: see the log lines above", err=True)
            raise typer.Exit(1)
        with httpx.Client(base_url=base, headers=headers, timeout=10) as http:
            health = http.get("/health").json()
            typer.echo(
                f"stack up on {','.join(settings.zenoh_listen)} (namespace {settings.ns!r}), controller {base}:"
            )
            for s in health["services"]:
                typer.echo(f"  {s['kind']:<9} {s['id']}")
            body = {"policy": policy, "knot": knot, "trials": trials, "seed": seed, "note": "knotlab demo"}
            typer.echo(f"POST /runs {body}")
            made = http.post("/runs", json=body)
            if made.status_code != 201:
                typer.echo(f"the controller refused the run: {made.text}", err=True)
                raise typer.Exit(1)
            run_id = made.json()["run_id"]
            seen: set[str] = set()
            t0 = time.perf_counter()
            while True:
                run = http.get(f"/runs/{run_id}").json()
                for row in run["trial_rows"]:
                    if row["state"] in ("done", "error") and row["trial_id"] not in seen:
                        seen.add(row["trial_id"])
                        outcome = (
                            f"success={row['success']} knot={row['knot_found']!r} reason={row['reason']!r}"
                            if row["state"] == "done"
                            else f"error: {row['error']}"
                        )
                        typer.echo(
                            f"  [{len(seen)}/{trials}] {row['trial_id']} seed {row['seed']} on {row['sim_id']}: "
                            f"{outcome} ({time.perf_counter() - t0:.0f} s)"
                        )
                if run["finished"]:
                    break
                time.sleep(0.5)
            typer.echo("")
            typer.echo(http.get("/stats", params={"format": "markdown"}).text)
            typer.echo(f"dashboard: {base}/  (while a stack runs: knotlab up)")
        time.sleep(1.0)  # the recorder finishes a file shortly after its result
        episodes = sorted((settings.data / "episodes").glob(f"*{run_id}-0000*.mcap"))
        if episodes:
            from knotlab.recorder.episode import inspect_episode

            typer.echo(f"recorded: {episodes[-1]}")
            inspect_episode(episodes[-1])
        else:
            typer.echo("the recorder wrote no file for the first trial", err=True)
            code = 1
    finally:
        stack.stop()
    typer.echo("stack down.")
    raise typer.Exit(code)


runs_app = typer.Typer(
    help="Runs of knot trials on the controller of a running stack (knotlab up, docker compose up).",
    no_args_is_help=True,
)
app.add_typer(runs_app, name="runs")


def _controller():
    import httpx

    settings = _settings()
    headers = {"authorization": f"Bearer {settings.api_token}"} if settings.api_token else {}
    return httpx.Client(
        base_url=f"http://{settings.api_host}:{settings.api_port}", headers=headers, timeout=15
    )


def _call(http, method: str, path: str, **kw):
    import httpx

    try:
        r = http.request(method, path, **kw)
    except httpx.HTTPError as exc:
        typer.echo(
            f"knotlab runs: no controller at {http.base_url} ({exc}); start a stack with knotlab up", err=True
        )
        raise typer.Exit(1) from None
    if r.status_code >= 400:
        detail = (
            r.json().get("detail")
            if r.headers.get("content-type", "").startswith("application/json")
            else r.text
        )
        typer.echo(f"knotlab runs: {method} {path} -> {r.status_code}: {detail}", err=True)
        raise typer.Exit(2 if r.status_code in (401, 404, 422) else 1)
    return r


@runs_app.command("start")
def runs_start(
    policy: Annotated[str, typer.Option(help="expert, handcrafted or cae-lstm")] = "expert",
    knot: Annotated[str, typer.Option(help="overhand or bowknot")] = "overhand",
    rope: Annotated[str, typer.Option(help="red-blue (training) or white (unseen)")] = "red-blue",
    pattern: Annotated[int | None, typer.Option(help="overhand only: 1, 2 or 3 (default 1)")] = None,
    trials: Annotated[int, typer.Option(min=1, help="trials of the run (the paper: 20)")] = 20,
    seed: Annotated[int, typer.Option(help="the first trial's scenario seed")] = 0,
    max_steps: Annotated[int | None, typer.Option(min=1, help="cut trials short (plumbing checks)")] = None,
    model: Annotated[
        str | None,
        typer.Option(
            help="cae-lstm only: the checkpoint folder under KNOTLAB_MODELS_ROOT (default: default)"
        ),
    ] = None,
    record: Annotated[
        bool, typer.Option(help="whether the recorder writes each trial's MCAP file (--no-record: none)")
    ] = True,
    follow: Annotated[
        bool, typer.Option(help="follow the run with a progress bar, then print the tables")
    ] = True,
) -> None:
    """Queue a run (POST /runs) and, by default, follow it to the end."""
    body: dict[str, object] = {"policy": policy, "knot": knot, "rope": rope, "trials": trials, "seed": seed}
    if pattern is not None:
        body["pattern"] = pattern
    if max_steps is not None:
        body["max_steps"] = max_steps
    if model is not None:
        body["model"] = model
    if not record:
        body["record"] = False
    with _controller() as http:
        run = _call(http, "POST", "/runs", json=body).json()
        label = f"{policy} ({run['model']})" if run.get("model") else policy
        typer.echo(
            f"queued {run['run_id']}: {label} {knot} {rope} pattern {run['pattern']}, {trials} trials"
            + ("" if record else ", not recorded")
        )
        if not follow:
            return
        with _progress() as bar:
            task = bar.add_task(run["run_id"], total=trials, note="")
            while not run["finished"]:
                time.sleep(1.0)
                run = _call(http, "GET", f"/runs/{run['run_id']}").json()
                st = run["states"]
                bar.update(
                    task,
                    completed=st["done"] + st["error"] + st["cancelled"],
                    note=f"{run['successes']} ok, {st['error']} errors, {st['running']} running",
                )
        typer.echo(_call(http, "GET", "/stats", params={"format": "markdown"}).text)


@runs_app.command("list")
def runs_list() -> None:
    """Every run on the controller, newest first."""
    with _controller() as http:
        for r in _call(http, "GET", "/runs").json():
            st = r["states"]
            label = f"{r['policy']} ({r['model']})" if r.get("model") else r["policy"]
            typer.echo(
                f"{r['run_id']}  {label:<11} {r['knot']:<8} {r['rope']:<8} p{r['pattern'] or '-'}  "
                f"{st['done']}/{r['trials']} done, {r['successes']} ok, {st['error']} errors, "
                f"{st['queued']} queued, {st['running']} running"
            )


@runs_app.command("cancel")
def runs_cancel(run_id: Annotated[str, typer.Argument(help="e.g. run-0003")]) -> None:
    """Cancel a run's queued trials (running ones finish)."""
    with _controller() as http:
        r = _call(http, "POST", f"/runs/{run_id}/cancel").json()
        typer.echo(f"{run_id}: {r['just_cancelled']} queued trials cancelled")


@app.command()
def stats() -> None:
    """The controller's success tables (the paper's Tables II and III, Wilson 95% intervals)."""
    with _controller() as http:
        typer.echo(_call(http, "GET", "/stats", params={"format": "markdown"}).text)


sim_app = typer.Typer(help="The simulated world on its own (no bus).", no_args_is_help=True)
app.add_typer(sim_app, name="sim")


def _spec_from_options(knot: str, rope: str, pattern: int | None, seed: int, rope_rgb: str | None):
    from knotlab.messages import SpecError, TrialSpec

    rgb = None
    if rope_rgb is not None:
        try:
            rgb = [float(c) for c in rope_rgb.split(",")]
        except ValueError:
            raise typer.BadParameter(
                f"expected R,G,B floats in 0-1, got {rope_rgb!r}", param_hint="--rope-rgb"
            ) from None
        rope = "custom"
    try:
        return TrialSpec(
            f"snapshot-{seed}", knot=knot, rope=rope, pattern=pattern, seed=seed, rope_rgb=rgb
        ).validated()
    except SpecError as exc:
        raise typer.BadParameter(str(exc)) from None


@sim_app.command("snapshot")
def sim_snapshot(
    out: Annotated[Path, typer.Option(help="folder to create and write camera.png and overview.png into")],
    knot: Annotated[str, typer.Option(help="overhand or bowknot")] = "overhand",
    rope: Annotated[str, typer.Option(help="red-blue (training) or white (unseen)")] = "red-blue",
    pattern: Annotated[int | None, typer.Option(help="overhand only: 1, 2 or 3 (default 1)")] = None,
    seed: Annotated[int, typer.Option(help="scenario seed")] = 0,
    rope_rgb: Annotated[str | None, typer.Option(help="R,G,B in 0-1: a one-colour rope")] = None,
) -> None:
    """Build a scenario's initial state and write what the camera sees and an overview of the scene."""
    from PIL import Image

    from knotlab.sim.world import World

    spec = _spec_from_options(knot, rope, pattern, seed, rope_rgb)
    world = World()
    try:
        obs = world.reset(spec)
        out.mkdir(parents=True, exist_ok=True)
        Image.fromarray(obs.image).save(out / "camera.png")
        Image.fromarray(world.overview_image()).save(out / "overview.png")
    finally:
        world.close()
    typer.echo(
        json.dumps(
            {
                "camera": str(out / "camera.png"),
                "overview": str(out / "overview.png"),
                "spec": {"knot": spec.knot, "rope": spec.rope, "pattern": spec.pattern, "seed": spec.seed},
                "proximity": obs.proximity,
            }
        )
    )


def _progress():
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    return Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[note]}"),
        TimeRemainingColumn(),
        console=Console(stderr=True),
        transient=False,
    )


@app.command("eval")
def eval_(
    policy: Annotated[str, typer.Option(help="expert, handcrafted or cae-lstm")] = "expert",
    knot: Annotated[str, typer.Option(help="overhand or bowknot")] = "overhand",
    rope: Annotated[str, typer.Option(help="red-blue (training) or white (unseen)")] = "red-blue",
    rope_rgb: Annotated[
        str | None, typer.Option(help="R,G,B in 0-1: a one-colour rope with the training rope's physics")
    ] = None,
    pattern: Annotated[int | None, typer.Option(help="overhand only: 1, 2 or 3 (default 1)")] = None,
    trials: Annotated[int, typer.Option(min=1, help="trials; seeds seed, seed+1, ...")] = 20,
    seed: Annotated[int, typer.Option(help="first seed")] = 100,
    out: Annotated[
        Path | None, typer.Option(help="JSON list of trial records; an existing one is resumed")
    ] = None,
    model: Annotated[Path | None, typer.Option(help="checkpoint directory for learned policies")] = None,
    clock: Annotated[
        str, typer.Option(help="lockstep or realtime (in-process runs are always lockstep)")
    ] = "lockstep",
    workers: Annotated[int, typer.Option(min=1, help="processes; results identical to one")] = 1,
    max_steps: Annotated[
        int | None, typer.Option(min=1, help="cut trials short (plumbing checks); still judged")
    ] = None,
    inproc: Annotated[
        bool, typer.Option("--inproc", help="run in this process tree without the bus (required for now)")
    ] = False,
    nominal: Annotated[
        bool, typer.Option("--nominal", help="the seed's randomisation off (the hand-crafted tuning state)")
    ] = False,
) -> None:
    """Run knot trials and print successes with Wilson 95% intervals; write per-trial records with --out."""
    from knotlab.evaluate import EvalPlan, run_eval, wilson_interval

    _settings()
    if not inproc:
        raise typer.BadParameter(
            "only in-process evaluation exists so far: add --inproc (runs over the bus come with the controller)"
        )
    if clock not in ("lockstep", "realtime"):
        raise typer.BadParameter(f"expected lockstep or realtime, got {clock!r}", param_hint="--clock")
    if clock == "realtime":
        typer.echo(
            "note: --inproc runs in lockstep; --clock realtime applies to trials over the bus", err=True
        )
    base = _spec_from_options(knot, rope, pattern, seed, rope_rgb)
    template = replace(base, max_steps=max_steps, randomise=not nominal, policy=policy)
    plan = EvalPlan(template, trials, seed, policy, model, workers)
    with _progress() as bar:
        task = bar.add_task(f"{policy} {knot}", total=trials, note="")
        wins = [0]

        def tick(rec: dict) -> None:
            wins[0] += int(rec["success"])
            bar.update(task, advance=1, note=f"{wins[0]} ok")

        try:
            records = run_eval(plan, out, tick)
        except ValueError as exc:
            typer.echo(f"knotlab eval: {exc}", err=True)
            raise typer.Exit(2) from None
    k, n = sum(r["success"] for r in records), len(records)
    lo, hi = wilson_interval(k, n)
    label = f"{knot}" + (f" p{template.pattern}" if knot == "overhand" else "") + f", {template.rope}"
    errors = sum(1 for r in records if r.get("error"))
    wall = sum(r["wall_s"] for r in records) / max(n, 1)
    typer.echo(
        f"{'policy':<12} {'condition':<24} {'success':>14} {'95% interval':>16} {'errors':>7} {'wall/trial':>10}"
    )
    typer.echo(
        f"{policy:<12} {label:<24} {f'{100 * k / max(n, 1):.1f}% ({k}/{n})':>14} "
        f"{f'{100 * lo:.1f}-{100 * hi:.1f}%':>16} {errors:>7} {f'{wall:.1f} s':>10}"
    )


@app.command()
def collect(
    out: Annotated[Path, typer.Option(help="dataset folder (created; a non-empty one is appended to)")],
    policy: Annotated[str, typer.Option(help="the demonstrator: expert (or handcrafted)")] = "expert",
    knot: Annotated[str, typer.Option(help="overhand or bowknot")] = "overhand",
    pattern: Annotated[int | None, typer.Option(help="overhand only: 1, 2 or 3 (default 1)")] = None,
    rope: Annotated[str, typer.Option(help="red-blue (training) or white")] = "red-blue",
    trials: Annotated[int, typer.Option(min=1, help="episodes to keep")] = 15,
    keep: Annotated[str, typer.Option(help="success (as the paper) or all")] = "success",
    max_attempts: Annotated[
        int | None, typer.Option(min=1, help="give up after this many trials (default 3x --trials)")
    ] = None,
    seed: Annotated[int, typer.Option(help="first seed (demonstrations stay at 20000 and above)")] = 20000,
    workers: Annotated[int, typer.Option(min=1, help="processes")] = 1,
    max_steps: Annotated[int | None, typer.Option(min=1, help="cut trials short (plumbing checks)")] = None,
    model: Annotated[
        Path | None, typer.Option(help="checkpoint directory for a learned demonstrator")
    ] = None,
    miss_m: Annotated[
        float,
        typer.Option(
            min=0.0,
            help="recovery demonstrations: the expert aims action 2's first approach this far (m) "
            "beside the strand, misses, and re-approaches",
        ),
    ] = 0.0,
    noise_rad: Annotated[
        float,
        typer.Option(
            min=0.0,
            help="perturbed demonstrations: Gaussian noise of this std (rad) on the expert's arm "
            "joint targets, corrected at the next step",
        ),
    ] = 0.0,
) -> None:
    """Record demonstrations as MCAP episodes (in-process, no stack needed) and keep the successful ones."""
    from knotlab.evaluate import run_collect
    from knotlab.policy.base import Perturbation

    _settings()
    template = replace(_spec_from_options(knot, rope, pattern, seed, None), max_steps=max_steps)
    with _progress() as bar:
        task = bar.add_task(f"collect {policy} {knot}", total=trials, note="")
        tries = [0]

        def tick(s: int, ok: bool, kept: bool) -> None:
            tries[0] += 1
            bar.update(task, advance=int(kept), note=f"{tries[0]} attempts")

        try:
            report = run_collect(
                template,
                policy,
                out,
                trials,
                keep,
                max_attempts,
                seed,
                model,
                workers,
                tick,
                Perturbation(miss_m, noise_rad),
            )
        except ValueError as exc:
            typer.echo(f"knotlab collect: {exc}", err=True)
            raise typer.Exit(2) from None
    typer.echo(
        json.dumps(
            {
                "out": str(out),
                "kept": report.kept,
                "attempts": report.attempts,
                "successes": report.successes,
                "files": report.files,
            }
        )
    )
    if report.kept < trials:
        typer.echo(
            f"knotlab collect: kept {report.kept} of {trials} after {report.attempts} attempts", err=True
        )
        raise typer.Exit(1)


@app.command()
def train(
    data: Annotated[Path, typer.Option(help="dataset folder of recorded episodes (knotlab collect --out)")],
    out: Annotated[
        Path, typer.Option(help="checkpoint folder to write (model.safetensors, config.json, training.png)")
    ],
    config: Annotated[str, typer.Option(help="small (CPU default) or paper (Table I exactly)")] = "small",
    cae_epochs: Annotated[int, typer.Option(min=1, help="CAE epochs (the paper: 300)")] = 300,
    lstm_epochs: Annotated[int, typer.Option(min=1, help="LSTM epochs (the paper: 20000)")] = 20000,
    keep: Annotated[str, typer.Option(help="success (the paper: only successful runs) or all")] = "success",
    seed: Annotated[int, typer.Option(help="training seed")] = 0,
    input_noise: Annotated[
        float | None,
        typer.Option(min=0.0, help="std of the Gaussian noise on the LSTM's scaled inputs (default 0.02)"),
    ] = None,
    joint_weight: Annotated[
        float,
        typer.Option(help="weight of the joints' and proximity's errors in the LSTM loss (the paper: 1)"),
    ] = 1.0,
    cae_from: Annotated[
        Path | None,
        typer.Option(help="take the trained CAE of this checkpoint folder and train only the LSTM"),
    ] = None,
) -> None:
    """Train the paper's CAE-LSTM on recorded episodes: the CAE on the images, then the LSTM on
    the image features, joints and proximity, each scaled to -1..1; writes a checkpoint the cae-lstm policy loads."""
    from knotlab.policy.cae_lstm_train import TrainingError, TrainSettings
    from knotlab.policy.cae_lstm_train import train as run_training

    _settings()
    try:
        settings = TrainSettings(
            config=config,
            cae_epochs=cae_epochs,
            lstm_epochs=lstm_epochs,
            keep=keep,
            seed=seed,
            **({} if input_noise is None else {"input_noise": input_noise}),
            joint_weight=joint_weight,
            cae_from=None if cae_from is None else str(cae_from),
        )
    except TrainingError as exc:
        typer.echo(f"knotlab train: {exc}", err=True)
        raise typer.Exit(2) from None
    from dataclasses import asdict

    typer.echo(f"knotlab train: {data} -> {out}, settings {json.dumps(asdict(settings))}", err=True)
    with _progress() as bar:
        tasks = {
            "cae": bar.add_task("CAE  (images)", total=cae_epochs, note=""),
            "lstm": bar.add_task("LSTM (sequences)", total=lstm_epochs, note=""),
        }

        # a log file sees no live bar (rich draws it only on a terminal): a line every 5% instead
        logged = not sys.stderr.isatty()
        started = time.monotonic()

        def tick(stage: str, epoch: int, epochs: int, loss: float) -> None:
            bar.update(tasks[stage], completed=epoch + 1, note=f"loss {loss:.5f}")
            every = max(1, epochs // 20)
            if logged and ((epoch + 1) % every == 0 or epoch + 1 == epochs):
                typer.echo(
                    f"train {stage} epoch {epoch + 1}/{epochs} loss {loss:.5f} "
                    f"({time.monotonic() - started:.0f} s)",
                    err=True,
                )

        try:
            meta = run_training(data, out, settings, tick)
        except TrainingError as exc:
            typer.echo(f"knotlab train: {exc}", err=True)
            raise typer.Exit(2) from None
    t = meta["training"]
    typer.echo(
        json.dumps(
            {
                "out": str(out),
                "model_id": meta["model_id"],
                "episodes": meta["data"]["episodes"],
                "steps": meta["data"]["steps"],
                "cae_final_loss": round(t["cae_final_loss"], 6),
                "lstm_final_loss": round(t["lstm_final_loss"], 6),
                "seconds": round(t["cae_seconds"] + t["lstm_seconds"], 1),
            }
        )
    )


@app.command()
def pca(
    episodes: Annotated[list[Path], typer.Argument(help="episode .mcap files or folders of them")],
    out: Annotated[Path, typer.Option(help="folder for pca.png and pca.json")] = Path("pca"),
) -> None:
    """The paper's analysis of a learned policy: PCA of its LSTM hidden states over recorded
    episodes (trajectories in PC1-PC2 and PC1-PC3, each episode's averaged state by condition)."""
    from knotlab.policy.hidden_pca import AnalysisError, analyse

    try:
        summary = analyse(episodes, out)
    except AnalysisError as exc:
        typer.echo(f"knotlab pca: {exc}", err=True)
        raise typer.Exit(2) from None
    typer.echo(
        json.dumps(
            {
                "out": str(out),
                "episodes": summary["episodes"],
                "steps": summary["steps"],
                "explained_variance_ratio": summary["explained_variance_ratio"],
            }
        )
    )


@app.command()
def report(
    out: Annotated[
        Path, typer.Option(help="folder for report.html, report.md (+ report_files/), report.json")
    ],
) -> None:
    """The paper's tables beside its numbers (Wilson 95% intervals), the failure causes, the time per
    phase and the hidden-state PCA, from the controller's store and recordings under KNOTLAB_DATA
    (run it with the stack stopped)."""
    from knotlab.api.report import ReportError, build_report

    settings = _settings()
    try:
        summary = build_report(settings.data, out)
    except ReportError as exc:
        typer.echo(f"knotlab report: {exc}", err=True)
        raise typer.Exit(2) from None
    typer.echo(
        json.dumps(
            {
                "out": str(out),
                "html": str(out / "report.html"),
                "markdown": str(out / "report.md"),
                "runs": summary["runs"],
                "trials_ended": summary["trials_ended"],
                "pca_episodes": (summary["pca"] or {}).get("episodes", 0),
            }
        )
    )


@app.command()
def inspect(file: Annotated[Path, typer.Argument(help="an episode .mcap file")]) -> None:
    """Print an episode's channels, message counts, duration, spec and result."""
    from knotlab.recorder.episode import inspect_episode

    raise typer.Exit(inspect_episode(file))


@app.command()
def replay(
    file: Annotated[Path, typer.Argument(help="an episode .mcap file")],
    speed: Annotated[str, typer.Option(help="1, 10, any factor, or max")] = "1",
    ns: Annotated[str | None, typer.Option(help="namespace to publish into (default KNOTLAB_NS)")] = None,
) -> None:
    """Re-publish a recorded episode onto the bus, as the sim did, at its recorded pace or faster."""
    from knotlab.recorder.replay import replay_command

    _settings()
    raise typer.Exit(replay_command(file, speed=speed, ns=ns))


def _import_pybullet_onto_stderr() -> None:
    """Import pybullet once with its C-level "pybullet build time: ..." line sent to stderr, so a
    command's stdout holds only what the command prints (JSON, tables). Later imports reuse it."""
    import ctypes
    import os
    import sys

    try:
        sys.stdout.flush()
        saved = os.dup(1)
    except (OSError, ValueError):
        return
    try:
        os.dup2(2, 1)
        try:
            import pybullet  # noqa: F401
        except ImportError:
            pass
        ctypes.CDLL(None).fflush(None)  # the line sits in C's stdout buffer until flushed
    finally:
        os.dup2(saved, 1)
        os.close(saved)


def main() -> None:
    """Console-script entry point."""
    _import_pybullet_onto_stderr()
    app()


if __name__ == "__main__":
    main()
