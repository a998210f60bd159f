"""baker: lightmaps for Blender scenes, baked on Embree and checked against Cycles.

``import baker`` works without Blender; .blend input and Cycles comparisons need the
``blender`` extra (bpy).
"""

from .errors import BakeError  # noqa: F401
from .version import __version__  # noqa: F401


def bake(source, **settings):
    """Bake lightmaps for ``source`` (a .blend / .obj path or a `baker.scene.Scene`).

    See `baker.pipeline.BakeSettings` for the settings; returns a `baker.pipeline.BakeResult`.
    """
    from .pipeline import bake as _bake

    return _bake(source, **settings)
