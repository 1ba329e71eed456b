"""Mitsuba 3 renderer of the Tango dataset (``mtlpose-render``).

Modules, in data-flow order: ``config`` (the one schema of the settings, checked once), ``variant``
(Mitsuba variant), ``tango`` (procedural model, keypoints, CAD loading), ``materials`` (textures of
the detailed Tango), ``scene`` (the scene, moved per image; exact masks; window rendering), ``earth``
(the analytic Earth and its angular size), ``poses`` (random and trajectory sampling), ``look`` (the
simple and realistic looks; the camera model), ``writer`` (image files, contact sheet), ``dataset``
(shards, resume, labels through ``mtlpose.data.format``, merge) and ``cli`` (the Hydra app).
"""
