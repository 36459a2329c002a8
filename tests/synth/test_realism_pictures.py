"""synth/scans/realism.py's pictures: titles that say what they mean, no white band."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np


def test_object_title_spells_out_placement_and_source():
    from synth.scans.realism import _object_title

    fresh = _object_title(0, SimpleNamespace(synset="04379243", placement="wall", source="fresh"))
    assert fresh == ("object 0: table (04379243), placed against a wall; a fresh procedural model "
                     "(not from the CAD database)")
    altered = _object_title(3, SimpleNamespace(synset="03001627", placement="tucked",
                                               source="altered:03001627/abc"))
    assert "chair" in altered and "tucked under a table" in altered and "altered database CAD (03001627/abc)" in altered


def test_crop_to_content_keeps_every_inked_pixel_of_both_images_and_drops_the_white():
    from synth.scans.realism import _crop_to_content

    a = np.full((100, 200, 3), 255, np.uint8)
    b = a.copy()
    a[20:30, 40:50] = 0
    b[60:70, 150:160] = 90
    ca, cb = _crop_to_content([a, b], margin=2)
    assert ca.shape == cb.shape == (70 - 20 + 4, 160 - 40 + 4, 3)
    assert (ca < 250).sum() == (a < 250).sum() and (cb < 250).sum() == (b < 250).sum()
    assert ca[0].min() == 255 and ca[-1].min() == 255  # only the margin of white is left
