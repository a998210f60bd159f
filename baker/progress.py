"""Progress reporting for the commands: a tqdm bar on a terminal (`Progress`), and Ctrl-C
handling that lets a bake stop between batches (`CtrlC`). Used by ``baker bake`` and
``baker validate``; imports nothing heavy (tqdm loads with the first bar)."""

from __future__ import annotations

import sys


class Progress:
    """A tqdm bar on a terminal; nothing otherwise."""

    def __init__(self, enabled: bool):
        self.bar = None
        self.enabled = enabled and sys.stderr.isatty()
        self.stage = None

    def __call__(self, stage: str, frac: float) -> None:
        if not self.enabled:
            return
        from tqdm import tqdm

        if stage != self.stage:
            if self.bar is not None:
                self.bar.close()
            self.stage = stage
            self.bar = tqdm(total=1000, desc=f"{stage:>6}", unit="‰", leave=False,
                            bar_format="{desc} {bar} {percentage:3.0f}% {elapsed}<{remaining}")
        self.bar.n = int(min(max(frac, 0.0), 1.0) * 1000)
        self.bar.refresh()

    def close(self):
        if self.bar is not None:
            self.bar.close()


class CtrlC:
    """Ctrl-C while the bake traces asks it to stop after the batches in flight (its cancel
    callback: it raises Cancelled between batches) instead of raising KeyboardInterrupt into
    whatever the main thread is doing, which there is waiting on the worker threads' futures
    (an exception inside that bookkeeping can leave the process unable to exit). In the other
    stages, or pressed a second time, it interrupts at once."""

    COOPERATIVE = ("bake", "guide")  # stages whose loops poll the cancel callback

    def __init__(self, progress):
        self.progress, self.stage, self.requested, self.previous = progress, None, False, None

    def __call__(self, stage: str, frac: float) -> None:
        self.stage = stage
        self.progress(stage, frac)

    def cancel(self) -> bool:
        return self.requested

    def _on_sigint(self, signum, frame):
        if self.requested or self.stage not in self.COOPERATIVE:
            raise KeyboardInterrupt
        self.requested = True

    def __enter__(self):
        import signal

        try:
            self.previous = signal.signal(signal.SIGINT, self._on_sigint)
        except ValueError:  # not the main thread: leave Python's handler
            self.previous = None
        return self

    def __exit__(self, *exc):
        import signal

        if self.previous is not None:
            signal.signal(signal.SIGINT, self.previous)


class JsonLines:
    """Progress as one JSON object per line on ``stream`` (default stdout), for a process that
    another one watches (the Blender add-on's background bake): ``{"stage": "bake",
    "fraction": 0.42}``; `event` writes any other record (``{"done": ...}``, ``{"error": ...}``).
    A stage's fraction is written when it has moved by ``step`` or more since the last line."""

    def __init__(self, stream=None, step: float = 0.01):
        self.stream, self.step, self.last = stream, step, (None, -1.0)

    def __call__(self, stage: str, frac: float) -> None:
        frac = float(min(max(frac, 0.0), 1.0))
        if stage == self.last[0] and abs(frac - self.last[1]) < self.step and frac < 1.0:
            return
        self.last = (stage, frac)
        self.event({"stage": stage, "fraction": round(frac, 4)})

    def event(self, record: dict) -> None:
        import json

        out = self.stream or sys.stdout
        out.write(json.dumps(record) + "\n")
        out.flush()


def parse_line(line: str) -> dict | None:
    """A record `JsonLines` wrote, or None for any other line (a library's own output)."""
    import json

    line = line.strip()
    if not line.startswith("{"):
        return None
    try:
        record = json.loads(line)
    except ValueError:
        return None
    return record if isinstance(record, dict) else None
