"""Labels on pictures: measured in pixels of the font they are drawn in."""
from PIL import ImageFont

from artgen.pictures import fitted


def test_fitted_cuts_by_drawn_width_not_characters():
    font = ImageFont.load_default()
    wide, narrow = "W" * 30, "i" * 30
    for text in (wide, narrow, "microwave_0007_joint_1_v2"):
        label = fitted(text, 60, font)
        assert font.getlength(label) <= 60
        assert label == text or (label.endswith("...") and text.startswith(label[:-3]))
    # the same width holds more narrow letters than wide ones: not a character count
    assert len(fitted(narrow, 60, font)) > len(fitted(wide, 60, font))
    assert fitted("box", 60, font) == "box"                  # a fitting label is kept whole
    assert fitted(wide, 2, font) == ""                       # no room even for the mark
