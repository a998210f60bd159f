"""The operators: ``baker.unwrap``, ``baker.bake`` (``selected_only``: rebake the selected
objects), ``baker.cancel``, ``baker.validate``, ``baker.open_report``, ``baker.apply`` (the
lightmap preview), ``baker.texel_preview``, ``baker.preview_off``, ``baker.clear``.

Bakes and validations run in a background process (`jobs`). Invoked from the UI they are modal:
progress in the status bar and the panel, Esc or the panel's Cancel stops them (the earlier
lightmaps stay); run from a script or in background mode they block until done. Errors reach the
user as baker's one-line coded message (``self.report``)."""

from __future__ import annotations

import bpy
from bpy.props import BoolProperty

from . import bridge, jobs


def _fail(op, e) -> set:
    op.report({"ERROR"}, e.one_line() if hasattr(e, "one_line") else str(e))
    return {"CANCELLED"}


def _status(context, text: str | None) -> None:
    ws = getattr(context, "workspace", None)
    if ws is not None:
        ws.status_text_set(text)
    screen = getattr(context, "screen", None)
    if screen is not None:
        for area in screen.areas:
            area.tag_redraw()


class BAKER_OT_unwrap(bpy.types.Operator):
    """Unwrap and pack every baked object into the lightmap atlases (the LightmapUV layer)"""

    bl_idname = "baker.unwrap"
    bl_label = "Unwrap"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        from baker.errors import BakeError

        try:
            layout = bridge.unwrap(context)
        except BakeError as e:
            return _fail(self, e)
        sizes = ", ".join(f"{w}x{h}" for w, h in layout["sizes"])
        self.report({"INFO"}, f"unwrapped into {len(layout['sizes'])} atlas(es) {sizes}")
        return {"FINISHED"}


class _JobOperator:
    """A background job driven from a modal timer (UI) or a blocking loop (scripts)."""

    _timer = None
    job = None

    @classmethod
    def poll(cls, context):
        return not jobs.running()

    def start(self, context):  # -> jobs.Job (started) or raises BakeError
        raise NotImplementedError

    def finish(self, context, job) -> set:  # the job ended without error
        raise NotImplementedError

    def execute(self, context):
        from baker.errors import BakeError

        try:
            job = self.start(context)
        except BakeError as e:
            return _fail(self, e)
        try:
            job.wait()
            return self._end(context, job)
        finally:
            job.close()

    def invoke(self, context, event):
        if bpy.app.background or context.window is None:
            return self.execute(context)
        from baker.errors import BakeError

        try:
            self.job = self.start(context)
        except BakeError as e:
            return _fail(self, e)
        context.scene.baker.running = True
        self._timer = context.window_manager.event_timer_add(0.25, window=context.window)
        context.window_manager.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        job = self.job
        if event.type == "ESC":
            job.cancel_requested = True
        if event.type != "TIMER" and event.type != "ESC":
            return {"PASS_THROUGH"}
        ended = job.poll()
        b = context.scene.baker
        b.stage, b.progress = job.stage, job.fraction
        _status(context, f"Lightmaps: {job.kind} {job.stage} {100 * job.fraction:.0f} %  (Esc: cancel)")
        if not ended:
            return {"RUNNING_MODAL"}
        context.window_manager.event_timer_remove(self._timer)
        b.running = False
        _status(context, None)
        try:
            return self._end(context, job)
        finally:
            job.close()

    def _end(self, context, job) -> set:
        b = context.scene.baker
        b.running, b.stage, b.progress = False, "", 0.0
        if job.cancelled:
            b.message = "cancelled: the earlier lightmaps are unchanged"
            self.report({"WARNING"}, b.message)
            return {"CANCELLED"}
        if job.error:
            b.message = job.error
            self.report({"ERROR"}, job.error)
            return {"CANCELLED"}
        from baker.errors import BakeError

        try:
            return self.finish(context, job)
        except BakeError as e:
            return _fail(self, e)


class BAKER_OT_bake(_JobOperator, bpy.types.Operator):
    """Bake the lightmaps in a background process (unwrapping first where needed)"""

    bl_idname = "baker.bake"
    bl_label = "Bake Lightmaps"
    bl_options = {"REGISTER"}

    selected_only: BoolProperty(name="Selected Only", default=False,
                                description="rebake the selected objects only: the others' texels stay as "
                                            "they are, the atlas layout is kept, their light still counts")

    def start(self, context):
        if bridge.needs_unwrap(context):
            if self.selected_only:
                from baker.errors import InputError

                raise InputError("the layout is out of date (objects without LightmapUV, or other texel "
                                 "density settings since the last unwrap)",
                                 subject="scene", code="E-REBAKE-LAYOUT", fix="bake every object")
            bridge.unwrap(context)
        job = jobs.Job("bake", {})
        try:
            npz, blend = bridge.export(context, job.dir)
        except BaseException:
            job.close()
            raise
        selected = None
        if self.selected_only:
            selected = sorted(ob.name for ob in context.selected_objects
                              if ob.type == "MESH" and ob.baker.receive)
        job.spec.update(scene=str(npz), lightmapped_blend=str(blend), layout=bridge.layout_of(context.scene),
                        out=str(bridge.output_dir(context.scene)), selected=selected,
                        settings=bridge.settings_of(context.scene))
        return job.start()

    def finish(self, context, job):
        from pathlib import Path

        images = bridge.load_results(context, Path(job.result["out"]))
        b = context.scene.baker
        b.message = (f"baked {job.result['texels']} texels into {len(images)} atlas(es) in "
                     f"{job.result['seconds']:.1f} s")
        b.verdict = b.report = ""
        self.report({"INFO"}, b.message)
        if b.validate_after:
            return bpy.ops.baker.validate()
        return {"FINISHED"}


class BAKER_OT_validate(_JobOperator, bpy.types.Operator):
    """Check the last bake against Cycles (baker validate); the report opens in the browser"""

    bl_idname = "baker.validate"
    bl_label = "Validate"
    bl_options = {"REGISTER"}

    @classmethod
    def poll(cls, context):
        return not jobs.running() and bool(context.scene.baker.last_output)

    def start(self, context):
        b = context.scene.baker
        return jobs.Job("validate", {"out": b.last_output, "spp": int(b.validate_spp)}).start()

    def finish(self, context, job):
        b = context.scene.baker
        r = job.result
        b.report = r["report"]
        b.verdict = "passed" if r["passed"] else "failed: " + "; ".join(r["failures"])[:200]
        self.report({"INFO"} if r["passed"] else {"WARNING"}, f"validation {b.verdict}")
        if not bpy.app.background:
            bpy.ops.baker.open_report()
        return {"FINISHED"}


class BAKER_OT_open_report(bpy.types.Operator):
    """Open the last validation report in the system browser"""

    bl_idname = "baker.open_report"
    bl_label = "Open Report"

    @classmethod
    def poll(cls, context):
        return bool(context.scene.baker.report)

    def execute(self, context):
        from pathlib import Path

        bpy.ops.wm.url_open(url=Path(context.scene.baker.report).as_uri())
        return {"FINISHED"}


class BAKER_OT_cancel(bpy.types.Operator):
    """Stop the running bake or validation (the earlier lightmaps stay)"""

    bl_idname = "baker.cancel"
    bl_label = "Cancel"

    @classmethod
    def poll(cls, context):
        return jobs.running()

    def execute(self, context):
        jobs.CURRENT.cancel_requested = True
        return {"FINISHED"}


class _Preview:
    bl_options = {"REGISTER", "UNDO"}
    mode = "LIGHTMAP"

    def execute(self, context):
        if self.mode == "CHECKER" and bridge.needs_unwrap(context):
            from baker.errors import BakeError

            try:
                bridge.unwrap(context)
            except BakeError as e:
                return _fail(self, e)
        n = bridge.apply_preview(context, self.mode)
        if n == 0:
            self.report({"ERROR"}, "error[E-NO-LIGHTMAPS]: scene: nothing to preview; bake (or unwrap) first")
            return {"CANCELLED"}
        self.report({"INFO"}, f"preview on {n} material(s)")
        return {"FINISHED"}


class BAKER_OT_apply(_Preview, bpy.types.Operator):
    """Preview the lightmaps: materials show albedo x lightmap through LightmapUV (Preview Off undoes it)"""

    bl_idname = "baker.apply"
    bl_label = "Apply Preview"
    mode = "LIGHTMAP"


class BAKER_OT_texel_preview(_Preview, bpy.types.Operator):
    """Preview the texel density: a checker with one cell per lightmap texel (unwraps first where needed)"""

    bl_idname = "baker.texel_preview"
    bl_label = "Texel Density Preview"
    mode = "CHECKER"


class BAKER_OT_preview_off(bpy.types.Operator):
    """Take the preview off the materials, leaving them exactly as they were"""

    bl_idname = "baker.preview_off"
    bl_label = "Preview Off"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        bridge.remove_preview(context)
        return {"FINISHED"}


class BAKER_OT_clear(bpy.types.Operator):
    """Remove the lightmaps from the file: the preview, the images, the LightmapUV layers"""

    bl_idname = "baker.clear"
    bl_label = "Clear Lightmaps"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        return not jobs.running()

    def execute(self, context):
        bridge.clear(context)
        return {"FINISHED"}


CLASSES = (BAKER_OT_unwrap, BAKER_OT_bake, BAKER_OT_validate, BAKER_OT_open_report, BAKER_OT_cancel,
           BAKER_OT_apply, BAKER_OT_texel_preview, BAKER_OT_preview_off, BAKER_OT_clear)


def register():
    for c in CLASSES:
        bpy.utils.register_class(c)


def unregister():
    if jobs.CURRENT is not None:
        jobs.CURRENT.close()
    for c in reversed(CLASSES):
        bpy.utils.unregister_class(c)
