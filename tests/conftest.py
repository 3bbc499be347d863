"""Fixtures shared by several test files."""

import http.client
import importlib.util
import os
import shutil
import sqlite3
import subprocess
import sys
from pathlib import Path
from urllib.parse import urlencode

import pytest

from teeter.data.dataset import GenerateConfig, generate

TINY_GROUPS = ("4B-2D-Uni", "10B-3D-Uni")

CHROMIUM = Path(os.environ.get("TEETER_CHROMIUM", "/usr/bin/chromium"))
"""Debian's chromium, which the browser tests drive through Playwright."""
NEEDS = (
    "the browser tests need Debian's chromium (apt-get install -y chromium) and playwright "
    "(pip install -e '.[test]')"
)


def run_cli(*args: str) -> subprocess.CompletedProcess:
    """``python3 -m teeter ARGS`` in a subprocess, its output captured as text."""
    return subprocess.run([sys.executable, "-m", "teeter", *args], capture_output=True, text=True)


def one_line_error(result: subprocess.CompletedProcess, *needles: str) -> None:
    """The command failed as bad input must: exit status 2 and one line naming each of ``needles``."""
    assert result.returncode == 2, (result.returncode, result.stderr)
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    for needle in needles:
        assert needle in lines[0], lines[0]


def require_browser() -> None:
    """At the top of a browser test module: skip it, saying why, where chromium or playwright is
    missing; under CI (``TEETER_REQUIRE_BROWSER``) a browser that failed to install is a failure."""
    if not CHROMIUM.exists() or importlib.util.find_spec("playwright") is None:
        if os.environ.get("TEETER_REQUIRE_BROWSER"):
            pytest.fail(NEEDS, pytrace=False)
        pytest.skip(NEEDS, allow_module_level=True)


@pytest.fixture(scope="session")
def data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """2 groups x 8 scenes at 32 px (calibrated, so balanced), made once per test session."""
    out = tmp_path_factory.getbasetemp() / "teeter-tiny-data"
    config = GenerateConfig(groups=TINY_GROUPS, per_group=8, size=32, nudges=0, sampler="calibrated")
    generate(out, config, workers=1, progress=False)
    return out


# --- the human study (test_study, test_study_browser) ---------------------------------------

STUDY_GROUPS = ("4B-2D-Uni", "4B-3D-Uni")


def study_data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One small dataset per test session (the second module to ask finds it made)."""
    out = tmp_path_factory.getbasetemp() / "study-data"
    if not (out / "index.parquet").exists():
        generate(
            out,
            GenerateConfig(groups=STUDY_GROUPS, per_group=8, size=64, nudges=0, sampler="calibrated"),
            workers=2,
            progress=False,
        )
    return out


class Server:
    """``teeter study serve`` in a subprocess on a free loopback port."""

    def __init__(self, db: Path, port: int = 0, extra: tuple[str, ...] = ()) -> None:
        exe = shutil.which("teeter")
        cmd = [exe] if exe else [sys.executable, "-m", "teeter.cli"]
        self.log = open(db.with_suffix(".log"), "ab")  # noqa: SIM115
        self.proc = subprocess.Popen(
            [*cmd, "study", "serve", "--db", str(db), "--port", str(port), "--quiet", *extra],
            stdout=subprocess.PIPE,
            stderr=self.log,
            text=True,
        )
        line = self.proc.stdout.readline()
        assert "http://127.0.0.1:" in line, f"server did not start: {line!r}"
        self.port = int(line.split("http://127.0.0.1:")[1].split("/")[0])
        self.url = f"http://127.0.0.1:{self.port}"

    def request(self, method: str, path: str, body: dict[str, str] | None = None) -> tuple[int, bytes]:
        """One raw HTTP request (no client-side normalisation of the path)."""
        con = http.client.HTTPConnection("127.0.0.1", self.port, timeout=30)
        try:
            data = None
            headers = {}
            if body is not None:
                data = urlencode(body)
                headers["Content-Type"] = "application/x-www-form-urlencoded"
            con.request(method, path, body=data, headers=headers)
            resp = con.getresponse()
            return resp.status, resp.read()
        finally:
            con.close()

    def stop(self, kill: bool = False) -> None:
        if self.proc.poll() is None:
            self.proc.kill() if kill else self.proc.terminate()
            self.proc.wait(timeout=10)
        self.proc.stdout.close()
        self.log.close()


def order(db: Path, subject: int) -> list[str]:
    with sqlite3.connect(db) as con:
        rows = con.execute(
            "SELECT scene_id FROM assignments WHERE subject_id = ? ORDER BY position", (subject,)
        )
        return [r[0] for r in rows]


@pytest.fixture(scope="session")
def paper_registry(data: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A checkpoint registry holding 'paper': a towernet-s trained 2 epochs on the tiny dataset."""
    from teeter.learn.checkpoints import ship
    from teeter.learn.training import TrainConfig, train_and_evaluate

    root = tmp_path_factory.mktemp("registry")
    run = root / "run"
    cfg = TrainConfig(
        data=str(data), out=str(run), model="towernet-s", epochs=2, size=32, batch_size=4, val_fraction=0.25
    )
    train_and_evaluate(cfg, progress=False)
    ship(
        run,
        "paper",
        trained_on="the tiny test dataset",
        commands=["tests/conftest.py"],
        registry=root,
    )
    return root
