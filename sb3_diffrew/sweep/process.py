"""The subprocess of a cell: its output appended to a log, stopped with SIGTERM."""

from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import sys
from pathlib import Path

from ..common.safe_files import open_for_append


def _die_with_parent() -> None:
    """In the child, before exec: SIGTERM when the process that started it dies (a lost node,
    a killed Ray worker), so no training outlives its trial; train.py saves a checkpoint on
    SIGTERM."""
    libc = ctypes.CDLL("libc.so.6", use_errno=True)
    libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG = 1


class LoggedProcess:
    """A subprocess whose output is appended to a log file."""

    def __init__(self, cmd: list[str], log: Path, cwd: Path | None = None) -> None:
        # never through a link planted in the sweep folder's logs/ (closed in stop()/wait())
        self.log = os.fdopen(open_for_append(log.parent.parent, Path(log.parent.name, log.name)), "a")
        self.log.write(f"\n$ {' '.join(cmd)}\n")
        self.log.flush()
        self.proc = subprocess.Popen(cmd, stdout=self.log, stderr=subprocess.STDOUT, cwd=cwd,
                                     env={**os.environ, "PYTHONUNBUFFERED": "1"},
                                     preexec_fn=_die_with_parent if sys.platform == "linux" else None)

    def wait(self, timeout: float) -> int | None:
        """The exit code, or None while it runs after ``timeout`` seconds."""
        try:
            code = self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            return None
        self.log.close()
        return code

    def stop(self, grace_s: float = 120.0) -> None:
        """SIGTERM (train.py writes a checkpoint), SIGKILL after ``grace_s``."""
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=grace_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.log.close()
