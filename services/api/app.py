"""The controller's FastAPI application (HTTP side only; the store, scheduler and bus are handed in).

    GET  /health                 liveness, and the services seen on the bus
    POST /runs                   queue a run: one condition x N trials (201; 422 names a bad field);
                                 ``model`` names a cae-lstm checkpoint under the models root,
                                 ``record: false`` asks the recorder for no files
    GET  /runs                   every run with its trial counts, newest first
    GET  /runs/{run_id}          one run and its trials (each names its ``recording`` once closed)
    POST /runs/{run_id}/cancel   cancel the run's queued trials
    GET  /stats                  success rates with Wilson 95% intervals, as the paper's Tables II/III
                                 (Markdown with ``?format=markdown`` or ``Accept: text/markdown``)
    GET  /trials/{tid}/camera.png  the newest camera frame of a running trial
    GET  /trials/{tid}/recording   the trial's MCAP episode file (404 with the reason when none)
    GET  /                       the dashboard: services, queue, live camera, tables
    GET  /docs                   OpenAPI

With ``KNOTLAB_API_TOKEN`` set, every request but ``/health`` and the dashboard page itself needs
``Authorization: Bearer <token>``.
"""

from __future__ import annotations

import hmac
import io
from pathlib import Path
from typing import Any, Literal

from fastapi import Depends, FastAPI, HTTPException, Request, Response
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse, PlainTextResponse
from pydantic import BaseModel, ConfigDict, Field

from knotlab import __version__
from knotlab.config import CHECKPOINT_FILES, DEFAULT_MODEL
from knotlab.directory import ServiceDirectory
from knotlab.messages import LEARNED_POLICIES

from . import stats
from .camera import CameraFeed
from .recordings import EPISODE_NAME
from .scheduler import Scheduler
from .store import ResultsStore, RunError, RunRequest

DASHBOARD = Path(__file__).with_name("static") / "dashboard.html"


class RunBody(BaseModel):
    """The body of ``POST /runs``."""

    model_config = ConfigDict(extra="forbid")

    policy: str = Field(..., description="expert, handcrafted or cae-lstm: what the policy replicas run")
    knot: Literal["overhand", "bowknot"] = "overhand"
    rope: Literal["red-blue", "white", "custom"] = "red-blue"
    pattern: int | None = Field(None, description="overhand only: 1, 2 or 3 (default 1)")
    trials: int = Field(20, ge=1, le=10_000)
    seed: int = Field(0, ge=0, description="the first trial's scenario seed; trial i gets seed + i")
    randomise: bool = True
    clock: Literal["lockstep", "realtime"] = "lockstep"
    max_steps: int | None = Field(None, ge=1, description="cut trials short (plumbing checks, not science)")
    rope_rgb: list[float] | None = None
    rope_params: dict[str, float] | None = None
    note: str = Field("", max_length=500)
    model: str | None = Field(
        None,
        description=f"cae-lstm only: the checkpoint folder under the models root (default {DEFAULT_MODEL!r})",
    )
    record: bool = Field(True, description="whether the recorder writes each trial's MCAP file")


def checkpoint_problem(models_root: Path, name: str) -> str | None:
    """Why ``models_root/name`` is no checkpoint folder (what is missing), or None when it is one."""
    folder = models_root / name
    expected = f"expected {folder}/{CHECKPOINT_FILES[0]} and {CHECKPOINT_FILES[1]}"
    if not folder.is_dir():
        return f"no checkpoint {name!r} under {models_root}/ ({expected})"
    missing = [f for f in CHECKPOINT_FILES if not (folder / f).is_file()]
    if missing:
        return f"checkpoint {name!r} under {models_root}/ lacks {' and '.join(missing)} ({expected})"
    return None


def wants_markdown(accept: str) -> bool:
    """Whether an Accept header asks for ``text/markdown`` at least as much as for JSON."""
    quality: dict[str, float] = {}
    for part in accept.split(","):
        media, *params = (p.strip() for p in part.split(";"))
        q = 1.0
        for param in params:
            if param.startswith("q="):
                try:
                    q = float(param[2:])
                except ValueError:
                    q = 0.0
        quality[media.lower()] = max(q, quality.get(media.lower(), 0.0))
    markdown = quality.get("text/markdown", 0.0)
    return markdown > 0 and markdown >= quality.get("application/json", 0.0)


def create_app(
    directory: ServiceDirectory,
    store: ResultsStore | None = None,
    scheduler: Scheduler | None = None,
    camera: CameraFeed | None = None,
    token: str = "",
    models_root: Path | None = None,
    episodes_dir: Path | None = None,
) -> FastAPI:
    """The HTTP API over a live :class:`ServiceDirectory` (and, for runs, a store and scheduler).

    ``models_root`` is where a run's ``model`` must exist (unchecked when None); recordings are
    served from ``episodes_dir`` (KNOTLAB_DATA/episodes) and from nowhere else."""
    app = FastAPI(
        title="knotlab controller",
        version=__version__,
        description="Starts knot trials and reports success statistics like the paper's tables.",
    )

    def authorised(request: Request) -> None:
        if not token:
            return
        given = request.headers.get("authorization", "")
        if not hmac.compare_digest(given.encode(), f"Bearer {token}".encode()):
            raise HTTPException(
                401, "missing or wrong bearer token (Authorization: Bearer <KNOTLAB_API_TOKEN>)"
            )

    def need_store() -> ResultsStore:
        if store is None:
            raise HTTPException(503, "this controller has no results store")
        return store

    @app.exception_handler(RunError)
    def _run_error(request: Request, exc: RunError) -> JSONResponse:
        status = 404 if "no run" in str(exc) or "no trial" in str(exc) else 422
        return JSONResponse({"detail": str(exc)}, status_code=status)

    @app.get("/health", summary="Liveness of the controller and the services it sees on the bus")
    def health() -> dict:
        services = [{"kind": s.kind, "id": s.sid, "since": s.since} for s in directory.live()]
        body: dict[str, Any] = {"status": "ok", "version": __version__, "services": services}
        if store is not None:
            body["queued"] = store.queued()
        if scheduler is not None:
            body["running"] = [a.__dict__ for a in scheduler.running()]
        return body

    @app.post(
        "/runs",
        status_code=201,
        summary="Queue a run: one condition x N trials",
        dependencies=[Depends(authorised)],
    )
    def create_run(body: RunBody) -> dict:
        request = RunRequest(**body.model_dump())
        template = request.template()  # a RunError names the field: 422
        if models_root is not None and template.policy in LEARNED_POLICIES:
            problem = checkpoint_problem(models_root, template.model)
            if problem:
                raise HTTPException(422, f"model: {problem}")
        run = need_store().create_run(request)
        if scheduler is not None:
            scheduler.wake()
        return run

    @app.get(
        "/runs", summary="Every run with its trial counts, newest first", dependencies=[Depends(authorised)]
    )
    def list_runs() -> list[dict]:
        return need_store().runs()

    @app.get("/runs/{run_id}", summary="One run and its trials", dependencies=[Depends(authorised)])
    def get_run(run_id: str) -> dict:
        s = need_store()
        return {**s.run(run_id), "trial_rows": [t.to_dict() for t in s.trials(run_id)]}

    @app.post(
        "/runs/{run_id}/cancel", summary="Cancel a run's queued trials", dependencies=[Depends(authorised)]
    )
    def cancel_run(run_id: str) -> dict:
        cancelled = need_store().cancel_run(run_id)
        return {**need_store().run(run_id), "just_cancelled": cancelled}

    @app.get(
        "/stats",
        summary="Success rates with Wilson 95% intervals, laid out like the paper's tables",
        dependencies=[Depends(authorised)],
    )
    def get_stats(request: Request, format: Literal["json", "markdown"] | None = None) -> Response:
        rows = need_store().condition_counts()
        if format is None:  # an explicit ?format= wins over the Accept header
            format = "markdown" if wants_markdown(request.headers.get("accept", "")) else "json"
        if format == "markdown":
            return PlainTextResponse(stats.markdown(rows), media_type="text/markdown")
        return JSONResponse(stats.summary(rows))

    @app.get(
        "/trials/{trial_id}/camera.png",
        summary="The newest camera frame of a running trial",
        dependencies=[Depends(authorised)],
    )
    def camera_png(trial_id: str) -> Response:
        try:
            frame = camera.latest(trial_id) if camera is not None else None
        except ValueError as exc:  # an id that cannot be a key chunk
            raise HTTPException(422, f"trial_id: {exc}") from None
        if frame is None:
            raise HTTPException(404, f"no camera frame of trial {trial_id!r} (not running, or no frame yet)")
        from PIL import Image

        buf = io.BytesIO()
        Image.fromarray(frame).save(buf, format="PNG")
        return Response(buf.getvalue(), media_type="image/png", headers={"cache-control": "no-store"})

    @app.get(
        "/trials/{trial_id}/recording",
        summary="The trial's recorded episode (an MCAP file)",
        response_class=FileResponse,
        responses={404: {"description": "no recording, and why"}},
        dependencies=[Depends(authorised)],
    )
    def recording(trial_id: str) -> FileResponse:
        row = need_store().trial(trial_id)  # RunError "no trial": 404
        if row.state in ("queued", "running"):
            raise HTTPException(404, f"trial {trial_id!r} is {row.state}: it has no closed recording yet")
        if row.recording_state == "pending":
            raise HTTPException(
                404,
                f"trial {trial_id!r}: its recording is still being written (the recorder has not closed it)",
            )
        if not row.recording:
            raise HTTPException(404, f"trial {trial_id!r} has no recording: {row.recording_reason}")
        path = _episode_path(episodes_dir, row.recording)
        if path is None:
            raise HTTPException(
                404,
                f"trial {trial_id!r}: its recording {row.recording!r} is not in this controller's "
                f"episodes folder {episodes_dir} (moved, deleted, or another KNOTLAB_DATA)",
            )
        return FileResponse(path, media_type="application/octet-stream", filename=path.name)

    @app.get("/", response_class=HTMLResponse, summary="The dashboard", include_in_schema=False)
    def dashboard() -> str:
        return DASHBOARD.read_text()

    return app


def _episode_path(folder: Path | None, name: str) -> Path | None:
    """``folder/name`` when ``name`` is a plain file name of a file right in ``folder``, else None:
    whatever the store says, nothing outside the episodes folder is served."""
    if folder is None or not EPISODE_NAME.fullmatch(name):
        return None
    root = folder.resolve()
    path = (root / name).resolve()
    if path.parent != root or not path.is_file():
        return None
    return path
