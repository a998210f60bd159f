"""The background process of the add-on: ``python runner.py JOB.json`` (a bake: no bpy) or
``blender -b --factory-startup --python runner.py -- JOB.json`` (a validation: Cycles).

It prints progress and the outcome as JSON lines (`baker.progress.JsonLines`): ``{"stage",
"fraction"}``, then ``{"done": true, ...}`` or ``{"error": one-line message, "code"}``.
SIGTERM stops a bake between batches while it traces (at once in other stages, or when sent
twice): the output folder then stays as it was (baker writes through a staging folder).
No bake logic here: it calls ``baker.rebake.bake`` / ``baker.validate.validate``.
"""

import json
import signal
import sys

COOPERATIVE = ("bake", "guide")  # == baker.progress.CtrlC.COOPERATIVE: stages that poll cancel


def main(path: str) -> int:
    with open(path, encoding="utf-8") as f:
        job = json.load(f)
    for p in reversed(job.get("sys_path", [])):  # where the extension's wheels are installed
        if p not in sys.path:
            sys.path.insert(0, p)
    from baker.errors import BakeError, Cancelled
    from baker.progress import JsonLines

    lines = JsonLines()
    state = {"stage": None, "stop": False}

    def progress(stage, fraction):
        state["stage"] = stage
        lines(stage, fraction)

    def on_term(signum, frame):
        if state["stop"] or state["stage"] not in COOPERATIVE:
            raise KeyboardInterrupt
        state["stop"] = True

    signal.signal(signal.SIGTERM, on_term)
    try:
        if job["mode"] == "bake":
            from baker.rebake import bake

            r = bake(job["scene"], layout=job["layout"], out=job["out"], selected=job.get("selected"),
                     progress=progress, cancel=lambda: state["stop"],
                     lightmapped_blend=job.get("lightmapped_blend"), **job["settings"])
            lines.event({"done": True, "out": str(r.out_dir), "seconds": r.stats["seconds"],
                         "texels": r.stats["texels"], "atlases": len(r.lightmaps)})
        else:
            from baker.validate import validate

            rep = validate(job["out"], spp=job["spp"], progress=progress)
            lines.event({"done": True, "passed": bool(rep.passed), "failures": [str(f) for f in rep.failures],
                         "report": str(rep.report_dir / "report.html")})
    except BakeError as e:
        lines.event({"error": e.one_line(), "code": e.code})
        return e.exit_status
    except KeyboardInterrupt:
        e = Cancelled("cancelled", fix="the earlier lightmaps are unchanged")
        lines.event({"error": e.one_line(), "code": e.code})
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[-1]))
