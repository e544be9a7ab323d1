"""The 5x7 pixel font that labels the attention images (addon/pixel_text.py, no bpy in it)."""

import unittest

import numpy as np
from _load_addon import submodule


class PixelTextTest(unittest.TestCase):
    def setUp(self):
        self.font = submodule("pixel_text")

    def test_every_letter_and_digit_is_distinct_and_inked(self):
        chars = "ABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789"
        masks = {c: self.font.glyph(c) for c in chars}
        self.assertTrue(all(m.shape == (7, 5) and m.any() for m in masks.values()))
        packed = {m.tobytes() for m in masks.values()}
        self.assertEqual(len(packed), len(chars))  # no two characters look the same
        self.assertTrue(np.array_equal(self.font.glyph("w"), self.font.glyph("W")))  # words are shown upper case
        box = self.font.glyph("\u00e9")
        self.assertTrue(box[0].all() and box[-1].all())  # a character the font lacks is a box, not blank

    def test_lines_and_vertical_labels(self):
        line = self.font.render("HI")
        self.assertEqual(line.shape, (7, 11))
        self.assertFalse(line[:, 5].any())  # the blank column between the two characters
        self.assertTrue(np.array_equal(line[:, :5], self.font.glyph("H")))
        up = self.font.render_vertical("HI")
        self.assertEqual(up.shape, (11, 7))
        # Read bottom to top: the first character sits at the bottom, turned anticlockwise.
        self.assertTrue(np.array_equal(up[-5:], np.rot90(self.font.glyph("H"))))
        self.assertEqual(self.font.render("").shape, (7, 0))
