"""The layer preview: a grid of a few layers' paths, from any parsed G-code."""

from __future__ import annotations

import cv2
import numpy as np

from services.worker.slicer.gcode_parse import parse_gcode
from services.worker.slicer.preview import TILE_PX, choose_layers, preview_png, render_preview


def test_layers_are_spread_from_first_to_last():
    assert choose_layers(np.arange(23), 6) == [0, 4, 9, 13, 18, 22]
    assert choose_layers(np.array([-1, 0, 1]), 6) == [0, 1]


def test_the_grid_shows_six_layers_in_colour(track_sliced):
    img = render_preview(parse_gcode(track_sliced.gcode))
    assert img.shape == (2 * TILE_PX, 3 * TILE_PX, 3)
    for r in range(2):
        for c in range(3):
            tile = img[r * TILE_PX + 30:(r + 1) * TILE_PX, c * TILE_PX:(c + 1) * TILE_PX]
            assert np.count_nonzero(tile.max(axis=2) > 100) > 2000  # paths drawn in every tile
    png = cv2.imdecode(np.frombuffer(preview_png(parse_gcode(track_sliced.gcode)), np.uint8), cv2.IMREAD_COLOR)
    assert png.shape == img.shape


def test_a_file_without_extrusion_still_renders():
    img = render_preview(parse_gcode("G28\nG1 X10 Y10 F3000\n"))
    assert img.shape[0] == TILE_PX
