"""Helpers shared by the rwref.viz tests (fixtures, so no test module imports another)."""

import base64
import os
import re
import shutil
import subprocess

import numpy as np
import pytest

from rwref.data.classes import FREE
from rwref.viz.commands import unpack_command

CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def _decode_page(text: str) -> list:
    """The command dicts a page exported by rwref.viz.html_export replays, in order."""
    block = text.split("var rwrefCommands = [", 1)[1].split("];", 1)[0]
    return [unpack_command(base64.b64decode(s)) for s in re.findall(r'"([A-Za-z0-9+/=]+)"', block)]


@pytest.fixture
def decode_page():
    return _decode_page


def _world(grid, cars=((8.0, -4.0), (-16.0, 4.0), (20.0, -8.0)), building=True):
    """A ground plane of driveable surface, a few 4.8 x 2.4 m cars and a building."""
    occ = np.full(grid.shape, FREE, dtype=np.uint8)
    occ[:, :, 0] = 11                                   # driveable_surface
    v = grid.voxel_size

    def fill(x0, x1, y0, y1, z0, z1, c):
        i = lambda a, ax: int(np.clip(np.floor((a - grid.range_min[ax]) / v), 0, grid.shape[ax]))
        occ[i(x0, 0):i(x1, 0), i(y0, 1):i(y1, 1), i(z0, 2):i(z1, 2)] = c

    for x, y in cars:
        fill(x, x + 4.8, y, y + 2.4, -0.2, 1.4, 4)      # car
    if building:
        fill(-28.0, -12.0, -32.0, -20.0, -0.2, 4.6, 15)  # manmade
    return occ


@pytest.fixture
def synthetic_world():
    return _world


def _screenshot(html_path, png_path, tmp_path):
    exe = shutil.which("chromium")
    if exe is None:
        pytest.skip("chromium is not installed")
    import cv2
    cmd = [exe, *CHROMIUM_FLAGS, f"--user-data-dir={tmp_path / 'chromium-profile'}",
           f"--screenshot={png_path}", "--window-size=800,600", "--virtual-time-budget=5000",
           str(html_path) if str(html_path).startswith("http://127.0.0.1:")
           else "file://" + os.path.abspath(html_path)]
    subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=90, check=True)
    bgr = cv2.imread(str(png_path), cv2.IMREAD_COLOR)
    assert bgr is not None, f"chromium wrote no screenshot at {png_path}"
    return bgr[:, :, ::-1].copy()


@pytest.fixture
def screenshot(tmp_path):
    return lambda html_path, png_path: _screenshot(html_path, png_path, tmp_path)
