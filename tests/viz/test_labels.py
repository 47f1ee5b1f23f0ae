"""Labels, the scale bar's length and the robot's ring."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from autonav.viz.labels import length_text, scale_bar_length_mm, text_png
from autonav.viz.meshcat_twin import ring_mesh


@pytest.mark.parametrize(
    "extent,expect", [(100.0, 20.0), (110.0, 20.0), (250.0, 50.0), (22.5, 2.0), (9.0, 1.0), (4.0, 0.5), (1e4, 2000.0)]
)
def test_scale_bar_is_a_round_length_near_a_fifth(extent, expect):
    assert scale_bar_length_mm(extent) == pytest.approx(expect)
    assert extent / 12.5 <= scale_bar_length_mm(extent) <= extent / 5


def test_length_text():
    assert length_text(20.0) == "20 mm" and length_text(0.5) == "0.5 mm"


def test_label_texture_has_the_letters_in_colour():
    png, aspect = text_png("END_B2", 0xDD3333, height_px=40)
    img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    assert img.shape[0] == 40 and img.shape[1] / img.shape[0] == pytest.approx(aspect)
    assert aspect > 3  # six letters
    red = (img[..., 2] > 150) & (img[..., 1] < 100)
    assert red.sum() > 100  # the letters
    assert np.median(img) < 40  # on a dark plaque
    assert text_png("\u00e9", 0xFFFFFF)[1] > 0  # non-ASCII becomes '?', no error


def test_ring_is_flat_and_two_sided():
    v, f = ring_mesh(2.0, 2.6, sides=32)
    r = np.linalg.norm(v[:, :2], axis=1)
    assert np.allclose(v[:, 2], 0) and np.allclose(np.sort(np.unique(r.round(9))), [2.0, 2.6])
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])[:, 2]
    assert (n > 0).sum() == (n < 0).sum() == len(f) // 2
