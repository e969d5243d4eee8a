"""The add-on's logic that needs no Blender: reading bodyport glTF files and their map,
driver expressions, joint offsets, frame rates, running the bodyport binary.

Nothing under io/ imports bpy, so it is unit-tested with plain pytest (tests/addon/test_io.py).
"""
