"""The Blender side of the add-on (bpy): importing avatars, live correctives, shape, clips,
FBX, and the operators and panel that wrap them. The maths lives in ../io/."""
