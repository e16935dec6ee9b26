"""A linked pair of pseudo-terminals made by socat: a real serial stack for device tests."""

from __future__ import annotations

import shutil
import subprocess
import time
from pathlib import Path

import pytest


class PtyPair:
    def __init__(self, folder: Path) -> None:
        if not shutil.which("socat"):
            pytest.skip("socat is not installed (apt-get install socat; .ci/run installs it)")
        folder.mkdir(parents=True, exist_ok=True)
        self.a = str(folder / "pty-a")
        self.b = str(folder / "pty-b")
        self.proc = subprocess.Popen(
            ["socat", "-d", "-d", f"pty,raw,echo=0,link={self.a}", f"pty,raw,echo=0,link={self.b}"],
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        deadline = time.monotonic() + 5
        while not (Path(self.a).exists() and Path(self.b).exists()):
            if time.monotonic() > deadline or self.proc.poll() is not None:
                self.close()
                why = self.proc.stderr.read() if self.proc.stderr else ""
                raise RuntimeError(f"socat did not create the pty pair in {folder}: {why[-500:]}")
            time.sleep(0.02)

    def close(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(3)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(3)
        if self.proc.stderr:
            self.proc.stderr.close()
