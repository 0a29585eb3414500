"""The distribution as a user meets it: console scripts with honest --help, a compose file that validates."""

from __future__ import annotations

import json
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent
SCRIPTS = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["scripts"]


@pytest.mark.parametrize("script", sorted(SCRIPTS))
def test_console_script_help(script: str) -> None:
    out = subprocess.run([str(BIN / script), "--help"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "knotlab" in out.stdout.lower()
    if script != "knotlab":
        assert "/svc/" in out.stdout  # each service says which keys it serves


def test_the_cli_keeps_pybullets_build_line_off_stdout() -> None:
    """pybullet prints "pybullet build time: ..." from C when imported; the CLI sends it to stderr so
    that what a command prints (JSON, tables) is all that is on stdout."""
    out = subprocess.run(
        [str(BIN / "knotlab"), "sim", "--help"], capture_output=True, text=True, timeout=60, cwd=REPO
    )
    assert out.returncode == 0, out.stderr
    assert "pybullet build time" not in out.stdout
    assert "pybullet build time" in out.stderr  # it was imported, and its line went to stderr


def test_installing_gives_no_packaging_warning(tmp_path: Path) -> None:
    """Building the package names every importable folder (no 'absent from the packages' warning)."""
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--no-build-isolation",
            "-w",
            str(tmp_path),
            str(REPO),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr
    assert "absent from the `packages` configuration" not in out.stdout + out.stderr
    wheel = next(tmp_path.glob("knotlab-*.whl"))
    import zipfile

    assert "knotlab/api/static/dashboard.html" in zipfile.ZipFile(wheel).namelist()


def test_package_dir_mapping_imports_from_the_service_folders() -> None:
    import knotlab.api.app
    import knotlab.sim.service

    assert Path(knotlab.sim.service.__file__).parent == REPO / "services" / "sim"
    assert Path(knotlab.api.app.__file__).parent == REPO / "services" / "api"


def test_compose_file_validates_and_runs_the_console_scripts() -> None:
    compose = BIN / "docker-compose"
    out = subprocess.run(
        [str(compose), "-f", str(REPO / "docker-compose.yml"), "config", "--format", "json"],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=REPO,
    )
    assert out.returncode == 0, out.stderr
    services = json.loads(out.stdout)["services"]
    assert set(services) == {"router", "sim", "policy", "recorder", "api"}
    for name in ("sim", "policy", "recorder", "api"):
        assert services[name]["command"] == [f"knotlab-{name}"]
        assert services[name]["environment"]["KNOTLAB_ZENOH_MODE"] == "client"
    # policy replicas must be scalable: no fixed container name or host port
    assert "container_name" not in services["policy"] and not services["policy"].get("ports")
    assert services["api"]["ports"][0]["host_ip"] == "127.0.0.1"
