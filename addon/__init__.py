"""Baker Lightmaps: the Blender extension of baker (a thin shell over the ``baker`` library).

Settings (`properties`: generated from ``baker.settings.SETTINGS``, the same defaults as the
command line), operators (`operators`: unwrap, bake, rebake selected, cancel, validate, preview,
clear), panels (`panels`: Properties > Render > Lightmaps and the 3D Viewport's sidebar). The
bake itself runs in a background process (`jobs`, `runner.py`) on the scene exported as a
``.npz`` bundle; `bridge` converts between Blender data and baker's.
"""

from . import operators, panels, properties

_MODULES = (properties, operators, panels)


def register():
    for m in _MODULES:
        m.register()


def unregister():
    for m in reversed(_MODULES):
        m.unregister()
