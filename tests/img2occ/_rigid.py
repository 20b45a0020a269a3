"""A rigid 4x4 transform from a rotation vector, for the stereo-cost tests."""

import numpy as np


def rigid(rotvec, t):
    """4x4 [R | t] with R = exp([rotvec]_x) (Rodrigues)."""
    w = np.asarray(rotvec, np.float64)
    theta = np.linalg.norm(w)
    Wx = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
    R = np.eye(3)
    if theta > 0:
        R += np.sin(theta) / theta * Wx + (1 - np.cos(theta)) / theta ** 2 * Wx @ Wx
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T
