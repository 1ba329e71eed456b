"""Mitsuba 3 renderer of the Tango dataset (``mtlpose-render``).

Modules, in data-flow order: ``variant`` (Mitsuba variant), ``tango`` (procedural model, keypoints,
CAD loading), ``materials`` (textures of the detailed Tango), ``scene`` (the scene, moved per image;
exact masks; window rendering), ``earth`` (the realistic look's analytic Earth), ``poses`` (random
and trajectory sampling), ``look`` (the simple and realistic looks; the camera model), ``writer``
(files, contact sheet), ``config`` (the schema of the Hydra config), ``dataset`` (settings, shards,
resume, merge) and ``cli`` (the Hydra app).
"""
