"""knotlab-api: the controller service (FastAPI over the bus)."""

from __future__ import annotations

import argparse
import sqlite3
import sys

import uvicorn

from knotlab.config import settings_or_exit
from knotlab.directory import ServiceDirectory
from knotlab.runtime import ServiceRuntime

from .app import create_app
from .camera import CameraFeed
from .scheduler import Scheduler
from .store import ResultsStore

DESCRIPTION = """\
The knotlab controller service.

It announces itself on the bus (liveliness token knot/svc/api/<id>, info queryable), keeps runs
and trials in SQLite (KNOTLAB_DATA/controller.sqlite3, WAL: a restart loses nothing, trials left
running are queued again), assigns queued trials to free sim workers and policy replicas seen on
the bus, and serves on KNOTLAB_API_HOST:KNOTLAB_API_PORT (default 127.0.0.1:8000):

  POST /runs {"policy": "expert", "knot": "overhand", "rope": "white", "pattern": 2, "trials": 20}
             (a cae-lstm run names a checkpoint under KNOTLAB_MODELS_ROOT: "model": "exp1")
  GET  /runs, /runs/<id>, /stats (?format=markdown), /health, / (dashboard), /docs (OpenAPI)
  GET  /trials/<id>/recording  the trial's MCAP file from KNOTLAB_DATA/episodes, once the recorder
                               has closed it (a run is finished only when all of its are)

With KNOTLAB_API_TOKEN set, requests need "Authorization: Bearer <token>"."""


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="knotlab-api",
        description=DESCRIPTION,
        epilog="Configured by KNOTLAB_* environment variables; see docs/config.md.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.parse_args(argv)
    settings = settings_or_exit()
    # uvicorn installs its own SIGINT/SIGTERM handlers and returns from run() on either
    try:
        store = ResultsStore(settings.data / "controller.sqlite3")
    except (RuntimeError, sqlite3.Error) as exc:
        print(f"knotlab-api: results store: {exc}", file=sys.stderr)
        return 2
    # the token is declared once uvicorn listens: whoever sees it can call the API at once (declared
    # before, `knotlab demo` met "connection refused" 0.1 s after the token; session 9)
    with ServiceRuntime("api", settings, install_signals=False, announce=False) as runtime:
        if settings.api_host not in ("127.0.0.1", "localhost", "::1") and not settings.api_token:
            runtime.log.warning(
                "the API is exposed without KNOTLAB_API_TOKEN: anyone who reaches the port can start runs",
                host=settings.api_host,
            )
        directory = ServiceDirectory(runtime.bus)
        scheduler = Scheduler(store, runtime.bus, directory, trial_timeout_s=settings.trial_timeout_s)
        camera = CameraFeed(runtime.bus)
        scheduler.start()
        try:
            config = uvicorn.Config(
                create_app(
                    directory,
                    store,
                    scheduler,
                    camera,
                    token=settings.api_token,
                    models_root=settings.models_root,
                    episodes_dir=settings.data / "episodes",
                ),
                host=settings.api_host,
                port=settings.api_port,
                log_level="warning",
                timeout_graceful_shutdown=1,
                lifespan="off",
            )
            _AnnouncingServer(config, runtime).run()
        finally:
            scheduler.stop()
            camera.close()
            directory.close()
            store.close()
    return 0


class _AnnouncingServer(uvicorn.Server):
    """uvicorn's server, which declares the service's liveliness token once it listens."""

    def __init__(self, config: uvicorn.Config, runtime: ServiceRuntime):
        super().__init__(config)
        self._runtime = runtime

    async def startup(self, sockets=None) -> None:
        await super().startup(sockets=sockets)
        if not self.should_exit:  # a port that cannot be bound ends startup with should_exit
            self._runtime.announce()


if __name__ == "__main__":
    raise SystemExit(main())
