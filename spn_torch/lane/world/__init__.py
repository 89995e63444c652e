"""Synthetic worlds: tracks, the camera, appearance, the renderer and the expert labeller.

=============================  ===========================================================
:mod:`.track`                  :class:`Track` geometry (arc length, projection) and JSON
:mod:`.shapes`                 procedural smooth loops and the named circuits
:mod:`.camera`                 :class:`Camera`, pixel rays, where they meet the floor
:mod:`.appearance`             :class:`Appearance`: colours, lighting, noise, camera jitter
:mod:`.floor_map`              per-track rasters: distance to the centreline, texture
:mod:`.surface`                floor and marking colour at each floor point
:mod:`.lighting`               background, gain / gradient / vignette, glare
:mod:`.sensor`                 blur, noise, quantization
:mod:`.renderer`               :class:`Renderer` putting them together
:mod:`.expert`, :mod:`.poses`  expert labels, poses near the lane
:mod:`.dataset`                :func:`make_dataset`: labelled frames
=============================  ===========================================================

Conventions: metres and radians; x right, y up; heading counterclockwise from +x; a pose is
``[x, y, heading]``. Labels: ``0 = UP``, ``1 = LEFT`` (turn counterclockwise), ``2 = RIGHT``.
Frames: uint8 ``(45, 80, 3)`` BGR.
"""
