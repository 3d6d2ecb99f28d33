"""The end-effector motion every robot-episode fixture records (imported by the make_*.py scripts
beside it).

The velocity changes from frame to frame, differently in each dimension and each episode, and
the gripper closes and opens again, so that normalised actions differ across a chunk and a
check that compares a model's denormalised prediction with the recording can fail. The motion
is still worked out by hand: for frame i of episode e (n frames), with s = e + 1,

    x     = x0 + 0.01 i + 0.001 s i^2          dx     = 0.01 + 0.001 s (2i + 1)
    y     = y0 + 0.02 sin(0.5 i + e)
    z     = 0.3 + 0.004 i - 0.0005 s i^2       dz     = 0.004 - 0.0005 s (2i + 1)
    roll  = pi, pitch = 0 (gripper pointing down)
    yaw   = yaw0 + rate i + 0.01 s i^2         dyaw   = rate + 0.01 s (2i + 1)
    g     = sin^2(pi i / n)                    0 (open) at i = 0, 1 (closed) at i = n/2, reopening

With roll pi and pitch 0 the rotation is Rz(yaw) Rx(pi), so R_{i+1} R_i^T = Rz(dyaw) and the
action's rotation vector is (0, 0, dyaw). Joints (where a format records them) drift as
0.1 j + 0.05 sin(0.3 i + j).
"""
import math


def pose(e, i, x0=0.4, y0=0.0, yaw0=0.0, rate=0.1):
    """[x, y, z, roll, pitch, yaw] of frame i of episode e."""
    s = e + 1
    return [x0 + 0.01 * i + 0.001 * s * i * i,
            y0 + 0.02 * math.sin(0.5 * i + e),
            0.3 + 0.004 * i - 0.0005 * s * i * i,
            math.pi,
            0.0,
            yaw0 + rate * i + 0.01 * s * i * i]


def gripper(i, n):
    """Gripper command of frame i of an n-frame episode: 0 open, 1 closed."""
    return math.sin(math.pi * i / n) ** 2


def joints(i):
    """The 7 joint positions of frame i."""
    return [0.1 * j + 0.05 * math.sin(0.3 * i + j) for j in range(7)]
