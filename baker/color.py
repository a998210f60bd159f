"""Colour facts shared by the baker, its scripts and tests (a leaf: imports no baker module)."""

from __future__ import annotations

import numpy as np

# Rec.709 / sRGB luminance of linear RGB: ``rgb @ LUMA``
LUMA = np.array([0.2126, 0.7152, 0.0722])
LUMA.flags.writeable = False
