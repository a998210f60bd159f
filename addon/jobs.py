"""Background processes: a bake or a validation runs in ``runner.py`` in another process, so
Blender stays responsive; `Job` starts it, reads its JSON-line progress, cancels it.

One job at a time (`CURRENT`). The operators drive it: from a modal timer in the UI, in a
blocking loop (`Job.wait`) from scripts and in background mode."""

from __future__ import annotations

import json
import os
import queue
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import bpy

RUNNER = Path(__file__).with_name("runner.py")
CURRENT: "Job | None" = None


def baker_path() -> str:
    """The folder that holds the ``baker`` package the add-on imported (the extension's
    site-packages, or a development install): the background process imports the same."""
    import baker

    return str(Path(baker.__file__).resolve().parents[1])


class Job:
    """One background run of ``runner.py`` on ``spec`` (its job file, see runner.py).

    stage, fraction: the progress last reported; result: the ``{"done": ...}`` record;
    error: the one-line coded message of a failure; cancelled: cancel() was called."""

    def __init__(self, kind: str, spec: dict, job_dir: Path | None = None):
        self.kind = kind
        self.dir = job_dir or Path(tempfile.mkdtemp(prefix="baker-job-"))
        self.spec = dict(spec, mode=kind, sys_path=[baker_path()])
        self.stage, self.fraction = "start", 0.0
        self.result = self.error = None
        self.cancelled = self.cancel_requested = False
        self.proc = None
        self._lines: queue.Queue = queue.Queue()

    def command(self) -> list[str]:
        job = str(self.dir / "job.json")
        if self.kind == "validate" and bpy.app.binary_path:  # Cycles: a Blender in background mode
            return [bpy.app.binary_path, "-b", "--factory-startup", "--python", str(RUNNER), "--", job]
        return [sys.executable, str(RUNNER), job]  # Blender's Python (bpy as a module: the same)

    def start(self) -> "Job":
        global CURRENT
        (self.dir / "job.json").write_text(json.dumps(self.spec), encoding="utf-8")
        self._stderr = open(self.dir / "stderr.txt", "wb")
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.proc = subprocess.Popen(self.command(), stdout=subprocess.PIPE, stderr=self._stderr,
                                     stdin=subprocess.DEVNULL, text=True, env=env)
        threading.Thread(target=self._read, daemon=True).start()
        CURRENT = self
        return self

    def _read(self):
        for line in self.proc.stdout:
            self._lines.put(line)
        self._lines.put(None)

    def poll(self) -> bool:
        """Read what the process reported; True once it has ended (result or error set)."""
        from baker.progress import parse_line

        ended = False
        while True:
            try:
                line = self._lines.get_nowait()
            except queue.Empty:
                break
            if line is None:
                ended = True
                break
            rec = parse_line(line)
            if rec is None:
                continue
            if "stage" in rec:
                self.stage, self.fraction = rec["stage"], float(rec["fraction"])
            elif "done" in rec:
                self.result = rec
            elif "error" in rec:
                self.error = rec["error"]
        if self.cancel_requested and not self.cancelled:
            self.cancel()
        if not ended:
            return False
        self.proc.wait()
        if self.result is None and self.error is None:
            tail = (self.dir / "stderr.txt").read_text(errors="replace").strip().splitlines()
            self.error = (f"error[E-BACKGROUND]: the background process ended with status "
                          f"{self.proc.returncode} ({tail[-1] if tail else 'no message'})")
        return True

    def cancel(self, grace: float = 10.0) -> None:
        """Stop the process (SIGTERM: between batches; killed after ``grace`` seconds)."""
        self.cancelled = True
        if self.proc is None or self.proc.poll() is not None:
            return
        self.proc.terminate()
        try:
            self.proc.wait(grace)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()

    def wait(self, interval: float = 0.1) -> "Job":
        while not self.poll():
            time.sleep(interval)
        return self

    def close(self) -> None:
        global CURRENT
        if self.proc is not None and self.proc.poll() is None:
            self.cancel()
        if getattr(self, "_stderr", None):
            self._stderr.close()
        shutil.rmtree(self.dir, ignore_errors=True)
        if CURRENT is self:
            CURRENT = None


def running() -> bool:
    return CURRENT is not None and CURRENT.proc is not None and CURRENT.proc.poll() is None
