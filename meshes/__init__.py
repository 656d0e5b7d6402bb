"""Surface generators (and shipped surface files) for muscle_fenics scenes.

Installed as ``muscle_fenics.meshes``; the files live in the top-level ``meshes/`` folder.
"""
