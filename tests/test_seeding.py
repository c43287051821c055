import numpy as np

from artgen.seeding import rng, seed_sequence


def test_named_children_are_stable_and_distinct():
    a = rng(1, "40147", "joint_0", 3).random(4)
    np.testing.assert_array_equal(a, rng(1, "40147", "joint_0", 3).random(4))
    assert not np.allclose(a, rng(1, "40147", "joint_0", 4).random(4))
    assert not np.allclose(a, rng(2, "40147", "joint_0", 3).random(4))
    # a fixed value: CRC32-named children must not change across versions
    assert seed_sequence(0, "a").spawn_key == (3904355907,)
