"""Mitsuba 3 renderer of the Tango dataset (``mtlpose-render``).

Modules, in data-flow order: ``variant`` (Mitsuba variant), ``tango`` (procedural model, keypoints,
CAD loading), ``scene`` (the scene, moved per image; exact masks; window rendering), ``poses``
(random and trajectory sampling), ``writer`` (files, contact sheet), ``dataset`` (settings,
shards, resume, merge) and ``cli`` (the Hydra app).
"""
