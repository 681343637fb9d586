"""Places (issue 27): the 2-point gravity-aware solver, the retrieval words and database, the
gravity-aware RANSAC verification, places sampled from a pointmap, and their persistence."""
from __future__ import annotations

import numpy as np
import pytest

from g3t_ros.geometry import Moments, simy3
from g3t_ros.geometry.minimal import apply_params, simy3_from_two_points
from g3t_ros.places.config import PlaceMatchConfig
from g3t_ros.places.database import PlaceDatabase
from g3t_ros.places.place import Place, PlaceError, place_of
from g3t_ros.places.verify import PlaceRejected, verify_places
from g3t_ros.places.words import POSITIONS, hamming, words_of


def _transform(p: np.ndarray, xyz: np.ndarray) -> np.ndarray:
    return apply_params(p[None], xyz)[0]


@pytest.mark.parametrize("with_scale", [False, True])
def test_two_point_solver_recovers_a_known_transform_exactly(with_scale):
    rng = np.random.default_rng(1)
    p_true = np.array([0.4, -0.2, 1.5, 2.3] + ([np.log(1.7)] if with_scale else []))
    src = rng.normal(size=(50, 2, 3))
    dst = _transform(p_true, src.reshape(-1, 3)).reshape(50, 2, 3)
    params, valid = simy3_from_two_points(src, dst, with_scale)
    assert valid.all()
    np.testing.assert_allclose(params, np.broadcast_to(p_true, params.shape), atol=1e-12)


def test_two_point_solver_is_ga_procrustes_on_two_points_and_flags_vertical_pairs():
    rng = np.random.default_rng(2)
    src, dst = rng.normal(size=(20, 2, 3)), rng.normal(size=(20, 2, 3))  # not related: least squares
    params, valid = simy3_from_two_points(src, dst, with_scale=True)
    for k in range(20):
        T = Moments.of(src[k], dst[k], None).solve_simy3()
        np.testing.assert_allclose(params[k], T.params, atol=1e-12)
    vertical = np.array([[[0.0, 0.0, 1.0], [0.0, 2.0, 1.0]]])  # one above the other: yaw undetermined
    _, valid = simy3_from_two_points(vertical, vertical + 1.0, with_scale=False)
    assert not valid.any()


def test_words_are_fixed_bits_of_the_descriptor():
    rng = np.random.default_rng(3)
    desc = rng.integers(0, 256, (100, 32), dtype=np.uint8)
    words = words_of(desc)
    assert words.shape == (100, 2) and words.dtype == np.uint16
    bits = np.unpackbits(desc, axis=1)
    np.testing.assert_array_equal(words[:, 1], (bits[:, POSITIONS[1]] << np.arange(16)).sum(axis=1))
    unused = np.setdiff1d(np.arange(256), POSITIONS.ravel())[0]  # flipping a bit no word samples keeps the words
    flipped = desc.copy()
    flipped[:, unused // 8] ^= np.uint8(1 << (7 - unused % 8))
    np.testing.assert_array_equal(words_of(flipped), words)
    assert (hamming(desc, flipped) == 1).all()


def _noisy_copy(desc: np.ndarray, flips: int, rng) -> np.ndarray:
    """Descriptors with ``flips`` random bits of each flipped (a good ORB match is ~30 bits off)."""
    bits = np.unpackbits(desc, axis=1)
    for row in bits:
        row[rng.choice(256, flips, replace=False)] ^= 1
    return np.packbits(bits, axis=1)


def test_database_retrieves_the_keyframe_that_sees_the_same_place():
    rng = np.random.default_rng(4)
    db = PlaceDatabase()
    places = {k: rng.integers(0, 256, (600, 32), dtype=np.uint8) for k in range(300)}
    for k, desc in places.items():
        db.add("robot1", k, words_of(desc))
    assert len(db) == 300 and not db.add("robot1", 7, words_of(places[7]))  # an entry is added once
    for k in (0, 123, 299):
        seen_again = _noisy_copy(places[k][rng.permutation(600)[:400]], 30, rng)  # 2/3 of its keypoints
        hits = db.query(words_of(seen_again), top_k=3)
        assert hits[0].key == k and hits[0].group == "robot1", hits
        assert hits[0].score > 5 * hits[1].score
        assert db.query(words_of(seen_again), top_k=3, exclude_group="robot1") == []


def _place(stamp: int, xyz: np.ndarray, desc: np.ndarray) -> Place:
    return Place(stamp, 0, xyz.astype(np.float32), desc, words_of(desc))


@pytest.mark.parametrize("with_scale", [False, True])
def test_verification_recovers_the_transform_with_outliers(with_scale):
    rng = np.random.default_rng(5)
    p_true = np.array([0.8, 0.1, -0.6, -1.2] + ([np.log(0.8)] if with_scale else []))
    xyz_b = rng.uniform(-2, 2, (400, 3))
    xyz_a = _transform(p_true, xyz_b)
    wrong = rng.random(400) < 0.6  # 60 % of the keypoints matched to the wrong 3-D point
    xyz_a[wrong] = rng.uniform(-2, 2, (wrong.sum(), 3))
    desc = rng.integers(0, 256, (400, 32), dtype=np.uint8)
    match = verify_places(_place(1, xyz_a, desc), _place(2, xyz_b, _noisy_copy(desc, 20, rng)), PlaceMatchConfig(),
                          with_scale, np.random.default_rng(0))
    np.testing.assert_allclose(match.T_a_b, simy3.matrix(p_true), atol=1e-6)
    assert match.inliers == (~wrong).sum() and match.matches == 400


def test_verification_rejects_places_that_do_not_match():
    rng = np.random.default_rng(6)
    desc = rng.integers(0, 256, (300, 32), dtype=np.uint8)
    a = _place(1, rng.uniform(-2, 2, (300, 3)), desc)
    unrelated = _place(2, rng.uniform(-2, 2, (300, 3)), rng.integers(0, 256, (300, 32), dtype=np.uint8))
    with pytest.raises(PlaceRejected) as err:
        verify_places(a, unrelated, PlaceMatchConfig(), False, np.random.default_rng(0))
    assert err.value.reason == "few_matches"
    same_words_other_geometry = _place(3, rng.uniform(-2, 2, (300, 3)), desc)  # right descriptors, random points
    with pytest.raises(PlaceRejected) as err:
        verify_places(a, same_words_other_geometry, PlaceMatchConfig(), False, np.random.default_rng(0))
    assert err.value.reason == "few_inliers"


def test_place_of_samples_the_pointmap_at_keypoints_with_confidence():
    h, w = 12, 16
    v, u = np.mgrid[0:h, 0:w]
    points = np.stack([u, v, np.full((h, w), 2.0)], axis=-1).astype(np.float32)  # x = column, y = row
    conf = np.ones((h, w), np.float32)
    conf[0] = 0.0  # row 0 invalid
    conf[5, 5] = 0.2  # below half the median
    uv = np.array([[3.2, 4.9], [5.0, 5.0], [7.0, 0.0], [15.4, 11.4], [16.6, 3.0]])
    desc = np.arange(5 * 32, dtype=np.uint8).reshape(5, 32)
    place = place_of(42, 3, points, conf, uv, desc, conf_rel=0.5).validate()
    np.testing.assert_array_equal(place.xyz_chunk, [[3, 5, 2], [15, 11, 2]])
    np.testing.assert_array_equal(place.desc, desc[[0, 3]])
    assert place.stamp_ns == 42 and place.chunk_id == 3


def test_a_malformed_place_is_named():
    desc = np.zeros((2, 32), np.uint8)
    with pytest.raises(PlaceError, match="words"):
        Place(1, 0, np.zeros((2, 3), np.float32), desc, np.ones((2, 2), np.uint16)).validate()
    with pytest.raises(PlaceError, match="NaN"):
        Place(1, 0, np.full((2, 3), np.nan, np.float32), desc, words_of(desc)).validate()
    with pytest.raises(PlaceError, match="xyz_chunk"):
        Place(1, 0, np.zeros((2, 3), np.float64), desc, words_of(desc)).validate()


def test_places_are_saved_with_the_mapper_state_and_old_states_load(tmp_path):
    from g3t_ros.mapping.mapper import Mapper
    from g3t_ros.mapping.persistence import MapperStateError

    rng = np.random.default_rng(7)
    mapper = Mapper()
    places = [_place(s, rng.normal(size=(n, 3)), rng.integers(0, 256, (n, 32), dtype=np.uint8))
              for s, n in ((5, 40), (9, 0), (12, 7))]
    mapper.add_places(places)
    mapper.save(tmp_path / "state")
    loaded = Mapper.load(tmp_path / "state")
    assert sorted(loaded.places) == [5, 9, 12]
    for p in places:
        q = loaded.places[p.stamp_ns]
        for name in ("xyz_chunk", "desc", "words"):
            np.testing.assert_array_equal(getattr(q, name), getattr(p, name))
    (tmp_path / "state" / "places.npz").unlink()  # a state saved before places existed
    assert Mapper.load(tmp_path / "state").places == {}
    (tmp_path / "state" / "places.npz").write_bytes(b"not a zip")
    with pytest.raises(MapperStateError, match="places"):
        Mapper.load(tmp_path / "state")
