import numpy as np
import pytest
from PIL import Image

from artgen.assets import TextureBank, procedural_texture
from artgen.assets.textures import LOOKS
from artgen.errors import DataError, UsageError


def test_procedural_textures_are_deterministic_and_distinct():
    a = np.asarray(procedural_texture("wood", 5, 64))
    assert a.shape == (64, 64, 3)
    np.testing.assert_array_equal(a, np.asarray(procedural_texture("wood", 5, 64)))
    assert not np.array_equal(a, np.asarray(procedural_texture("wood", 6, 64)))
    means = {look: np.asarray(procedural_texture(look, 1, 64)).reshape(-1, 3).std(axis=0).sum()
             for look in LOOKS}
    assert means["wood"] > means["plastic"]          # grain has more variation than plastic
    with pytest.raises(UsageError, match="unknown texture look"):
        procedural_texture("gold", 0)


def test_folder_bank_filters_size_and_aspect(tmp_path):
    Image.new("RGB", (128, 128), "red").save(tmp_path / "ok.png")
    Image.new("RGB", (16, 16), "red").save(tmp_path / "small.png")
    Image.new("RGB", (512, 64), "red").save(tmp_path / "strip.jpg")
    (tmp_path / "sub").mkdir()
    Image.new("RGB", (100, 80), "blue").save(tmp_path / "sub" / "nested.jpg")
    (tmp_path / "notes.txt").write_text("not an image")
    (tmp_path / "broken.png").write_bytes(b"not a png")
    bank = TextureBank.from_folder(tmp_path, min_size=32, max_aspect=4)
    assert sorted(e.path.split("/")[-1] for e in bank.entries) == ["nested.jpg", "ok.png"]
    assert bank.entries[0].image().mode == "RGB"


def test_dataset_bank_finds_partnet_images(partnet_root):
    bank = TextureBank.from_dataset(partnet_root, min_size=1, max_aspect=100)
    assert len(bank) == len(list(partnet_root.glob("*/images/*")))
    rng = np.random.default_rng(0)
    assert bank.sample(rng) in bank.entries


def test_empty_bank_and_missing_folder(tmp_path):
    with pytest.raises(DataError, match="empty"):
        TextureBank().sample(np.random.default_rng(0))
    with pytest.raises(FileNotFoundError, match="does not exist"):
        TextureBank.from_folder(tmp_path / "nope")
