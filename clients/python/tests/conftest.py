"""The real daemon for the tests: `target/release/ehsd` on its simulation bus, each run with its
own iceoryx2 instance and root, so parallel runs never meet. EHSD_BIN_DIR overrides where the
binaries are (default: the repository's target/release)."""

import itertools
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[3]
BIN = Path(os.environ.get("EHSD_BIN_DIR") or REPO / "target" / "release")
sys.path.insert(0, str(Path(__file__).resolve().parent))

# A root from the environment would override every test's own.
os.environ.pop("EHSD_IPC_ROOT", None)

_n = itertools.count()


def binary(name: str) -> str:
    p = BIN / name
    if not p.is_file():
        pytest.fail(f"{p} is missing: build it (cargo build --release --bins) or set EHSD_BIN_DIR")
    return str(p)


class Daemon:
    """ehsd with a generated config; `stop()` sends SIGTERM and waits for its summary."""

    def __init__(self, tmp: Path, seconds=None, extra: str = ""):
        tmp.mkdir(parents=True, exist_ok=True)
        self.tmp = tmp
        self.instance = f"py{os.getpid()}n{next(_n)}"
        self.root = str(tmp / "iox2")
        self.config = tmp / "ehsd.toml"
        # A host stall must not latch the "stall" fault, and the simulated axis enables itself
        # (start_enabled; the default waits for `enable`): these tests are about the interface.
        self.config.write_text(
            f'[rt]\npolicy = "best_effort"\n[safety]\nmax_missed_periods = 0\nstart_enabled = true\n{extra}\n'
            f'[telemetry]\ninstance = "{self.instance}"\nroot_path = "{self.root}"\n'
        )
        self.summary = tmp / "summary.json"
        args = [binary("ehsd"), "--config", str(self.config), "--status-json", str(self.summary)]
        if seconds is not None:
            args += ["--duration", str(seconds)]
        self.log = open(tmp / "ehsd.log", "wb")
        self.proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=self.log)

    def wait(self, timeout: float = 30.0) -> int:
        return self.proc.wait(timeout=timeout)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.log.close()

    def json_summary(self) -> dict:
        return json.loads(self.summary.read_text())

    def ctl(self, *args: str, timeout: float = 20.0):
        """`ehs-ctl --config ... --json ARGS`: (exit code, its JSON object or None, stderr)."""
        p = subprocess.run(
            [binary("ehs-ctl"), "--config", str(self.config), "--json", *args],
            capture_output=True,
            text=True,
            timeout=timeout,
        )
        out = p.stdout.strip()
        return p.returncode, (json.loads(out) if out else None), p.stderr


@pytest.fixture(scope="module")
def daemon(tmp_path_factory):
    d = Daemon(tmp_path_factory.mktemp("ehsd"))
    yield d
    d.stop()


@pytest.fixture
def wait_enabled():
    def wait(ax, timeout_s=10.0):
        return ax.wait_state("enabled", timeout_s)

    return wait


def pause(s: float = 0.1) -> None:
    time.sleep(s)
