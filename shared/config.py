"""One typed configuration for every knotlab process, read from ``KNOTLAB_*`` environment variables.

Each field of :class:`Settings` is read from ``KNOTLAB_<FIELD>`` (upper case). The config is locked:
an unknown ``KNOTLAB_*`` variable is an error (a typo must not become a silent default), and a bad
value stops the process at start with one line naming the variable and what it expected.
"""

from __future__ import annotations

import os
import re
import socket
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

ENV_PREFIX = "KNOTLAB_"
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
DEFAULT_MODEL = "default"
"""The checkpoint folder under ``models_root`` that a cae-lstm run uses when it names none."""
CHECKPOINT_FILES = ("config.json", "model.safetensors")
"""What a CAE-LSTM checkpoint folder holds (knotlab.policy.cae_lstm loads them)."""

_ENDPOINT_RE = re.compile(r"^(tcp|udp|quic|tls|ws|unixsock-stream)/.+$")
_NS_RE = re.compile(r"^[A-Za-z0-9_\-]+(/[A-Za-z0-9_\-]+)*$")


class ConfigError(ValueError):
    """A configuration value is wrong; the message names the variable and what it expected."""


def _split_endpoints(value: object) -> list[str]:
    if isinstance(value, str):
        return [v.strip() for v in value.split(",") if v.strip()]
    return list(value)  # type: ignore[arg-type]


class Settings(BaseModel):
    """Every knob of the system; field ``x`` is the environment variable ``KNOTLAB_X``."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    ns: str = Field("knot", description="key namespace: every zenoh key starts with it")
    zenoh_mode: Literal["peer", "client", "router"] = Field(
        "peer", description="zenoh session mode of a service (client against a router in docker)"
    )
    zenoh_connect: list[str] = Field(
        default_factory=lambda: [DEFAULT_ENDPOINT],
        description="comma-separated endpoints a service connects to",
    )
    zenoh_listen: list[str] = Field(
        default_factory=lambda: [DEFAULT_ENDPOINT],
        description="comma-separated endpoints the stack's router listens on (knotlab up)",
    )
    zenoh_multicast: bool = Field(False, description="multicast scouting (off: loopback stacks stay apart)")
    data: Path = Field(Path("./data"), description="where every service keeps its files")
    api_host: str = Field("127.0.0.1", description="address the HTTP API binds to")
    api_port: int = Field(8000, ge=1, le=65535, description="port of the HTTP API")
    api_token: str = Field("", description="bearer token required by the API when set")
    service_id: str = Field("", description="id of this service instance (default: host-pid)")
    log_level: Literal["debug", "info", "warning", "error"] = Field("info", description="log level")
    log_format: Literal["kv", "json"] = Field("kv", description="log line format on stderr")
    max_payload_bytes: int = Field(
        4_000_000, ge=1024, description="payloads larger than this are dropped as oversized"
    )
    command_timeout_s: float = Field(
        10.0,
        gt=0,
        le=600,
        description="lockstep: seconds the sim waits for a command before it ends the trial",
    )
    models_root: Path = Field(
        Path("models"), description="the folder of checkpoint folders: a run's model names one of them"
    )
    model_dir: Path = Field(
        Path("models") / DEFAULT_MODEL,
        description="policy: the CAE-LSTM checkpoint a replica loads for a trial that names no model "
        "(default: KNOTLAB_MODELS_ROOT/default)",
    )
    trial_timeout_s: float = Field(
        900.0, gt=0, description="controller: seconds a trial may run before it is counted as an error"
    )
    foxglove_port: int = Field(0, ge=0, le=65535, description="recorder's Foxglove WebSocket port (0: off)")

    @model_validator(mode="before")
    @classmethod
    def _model_dir_under_root(cls, data: object) -> object:
        # model_dir follows models_root unless it is set itself (KNOTLAB_MODEL_DIR keeps working)
        if isinstance(data, dict) and "models_root" in data and "model_dir" not in data:
            return {**data, "model_dir": Path(str(data["models_root"])) / DEFAULT_MODEL}
        return data

    @field_validator("zenoh_connect", "zenoh_listen", mode="before")
    @classmethod
    def _endpoints(cls, value: object) -> list[str]:
        endpoints = _split_endpoints(value)
        for ep in endpoints:
            if not _ENDPOINT_RE.match(ep):
                raise ValueError(f"a zenoh endpoint like {DEFAULT_ENDPOINT}, got {ep!r}")
        return endpoints

    @field_validator("ns")
    @classmethod
    def _namespace(cls, value: str) -> str:
        if not _NS_RE.match(value):
            raise ValueError(f"a key prefix of letters, digits, '-', '_' and '/', got {value!r}")
        return value

    def instance_id(self, kind: str) -> str:
        """The id a service of ``kind`` announces itself under."""
        if self.service_id:
            return self.service_id
        host = re.sub(r"[^A-Za-z0-9_\-]", "-", socket.gethostname())[:24] or "host"
        return f"{host}-{os.getpid()}"

    def describe(self) -> dict[str, object]:
        """The config as plain data for the start-up dump (the token is masked)."""
        data = self.model_dump(mode="json")
        if data.get("api_token"):
            data["api_token"] = "***"
        return data


def _env_name(field: str) -> str:
    return ENV_PREFIX + field.upper()


def load_settings(environ: Mapping[str, str] | None = None, **overrides: object) -> Settings:
    """Read :class:`Settings` from ``environ`` (default ``os.environ``); ``overrides`` win over it.

    Raises :class:`ConfigError` naming the first bad or unknown variable.
    """
    env = os.environ if environ is None else environ
    known = {_env_name(f): f for f in Settings.model_fields}
    raw: dict[str, object] = {}
    for name, value in env.items():
        if not name.startswith(ENV_PREFIX):
            continue
        if name not in known:
            raise ConfigError(f"{name}: unknown setting (known: {', '.join(sorted(known))})")
        raw[known[name]] = value
    raw.update(overrides)
    try:
        return Settings(**raw)
    except ValidationError as exc:
        err = exc.errors()[0]
        field = str(err["loc"][0]) if err["loc"] else "?"
        expected = Settings.model_fields[field].description if field in Settings.model_fields else ""
        msg = err["msg"].removeprefix("Value error, ")
        raise ConfigError(f"{_env_name(field)}={raw.get(field)!r}: {msg} (expected: {expected})") from None


def loopback_stack_env(
    port: int, ns: str, environ: Mapping[str, str] | None = None, **extra: str
) -> dict[str, str]:
    """An environment for one isolated local stack (tests, benchmarks): ``environ`` without its
    ``KNOTLAB_*`` variables, plus a namespace and one loopback endpoint on ``port``; ``extra``
    adds ``KNOTLAB_*`` variables."""
    env = {
        k: v for k, v in (os.environ if environ is None else environ).items() if not k.startswith(ENV_PREFIX)
    }
    endpoint = f"tcp/127.0.0.1:{port}"
    env.update(KNOTLAB_NS=ns, KNOTLAB_ZENOH_LISTEN=endpoint, KNOTLAB_ZENOH_CONNECT=endpoint, **extra)
    return env


def settings_or_exit(**overrides: object) -> Settings:
    """Load settings for a process entry point; on a bad value print one line and exit with status 2."""
    try:
        return load_settings(**overrides)
    except ConfigError as exc:
        print(f"knotlab: config error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
