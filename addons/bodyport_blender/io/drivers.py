"""Driver expressions for live pose correctives.

A corrective's weight is one entry of R − I, R the joint's local rotation in the model's joint
frame. The add-on gives every bone the model's axes as its rest frame, so a pose bone's local
quaternion (w, x, y, z) *is* the joint rotation and each entry is a short quadratic: a Blender
"simple expression" (evaluated in C, no Python, so it works with script auto-run off and
without the add-on).
"""

from __future__ import annotations

MAX_EXPRESSION = 256  # bytes Blender keeps of a driver expression

# entry (row, col) of R − I for the unit quaternion (w, x, y, z), and the channels it reads
_ENTRIES = {
    (0, 0): "-2*(y*y+z*z)",
    (0, 1): "2*(x*y-w*z)",
    (0, 2): "2*(x*z+w*y)",
    (1, 0): "2*(x*y+w*z)",
    (1, 1): "-2*(x*x+z*z)",
    (1, 2): "2*(y*z-w*x)",
    (2, 0): "2*(x*z-w*y)",
    (2, 1): "2*(y*z+w*x)",
    (2, 2): "-2*(x*x+y*y)",
}
CHANNEL = {"w": "ROT_W", "x": "ROT_X", "y": "ROT_Y", "z": "ROT_Z"}


def corrective_expression(row: int, col: int) -> tuple:
    """(expression, variables) for entry (row, col) of R − I; variables are names of CHANNEL."""
    if (row, col) not in _ENTRIES:
        raise ValueError(f"R - I has no entry ({row}, {col})")
    expr = _ENTRIES[(row, col)]
    used = sorted({c for c in expr if c in CHANNEL}, key="wxyz".index)
    assert len(expr.encode()) < MAX_EXPRESSION
    return expr, used


def evaluate(expr: str, values: dict) -> float:
    """The expression's value for channel values {"w": .., ...} (for tests; Blender evaluates the real ones)."""
    return float(eval(expr, {"__builtins__": {}}, dict(values)))  # noqa: S307 - our own fixed strings
