"""Errors that reach the user: each has a code, the object or file it concerns and the fix.

The CLI prints ``baker: error[CODE]: subject: message; fix`` on one line and exits non-zero.
"""

from __future__ import annotations


class BakeError(Exception):
    """Base class of every error baker reports to the user.

    code:    short stable identifier, e.g. ``E-NAN-VERTEX``
    subject: what it concerns, e.g. ``object "Cube"`` or ``file "x.blend"`` (may be empty)
    fix:     what the user should do (may be empty)
    """

    code = "E-BAKE"
    exit_status = 2

    def __init__(self, message: str, *, subject: str = "", fix: str = "", code: str | None = None):
        self.message = message
        self.subject = subject
        self.fix = fix
        if code is not None:
            self.code = code
        super().__init__(self.one_line())

    def one_line(self) -> str:
        parts = [f"error[{self.code}]: "]
        if self.subject:
            parts.append(f"{self.subject}: ")
        parts.append(self.message)
        if self.fix:
            parts.append(f"; {self.fix}")
        return "".join(parts)


class InputError(BakeError):
    """The input file or scene is unusable (missing file, bad mesh, bad map)."""

    code = "E-INPUT"


class SettingsError(BakeError):
    """A bake setting is out of range."""

    code = "E-SETTINGS"


class OutputError(BakeError):
    """The output location cannot be written."""

    code = "E-OUTPUT"


class ChartError(BakeError):
    """Unwrapping or packing failed."""

    code = "E-CHARTS"


class BlenderError(BakeError):
    """bpy is missing or Blender refused an operation."""

    code = "E-BLENDER"


class Cancelled(BakeError):
    """The bake was cancelled by the user (Ctrl-C or a cancel callback)."""

    code = "E-CANCELLED"
    exit_status = 130
