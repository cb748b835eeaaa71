"""Vocabulary files as a notebook user meets them (issue #16): train once, build a map that
references the file, load the map beside it or with an explicit path, and get a clear error
for the wrong file."""
import os
import shutil

import numpy as np
import pytest

import changedet as cd


@pytest.fixture(scope="module")
def city(small_map, tmp_path_factory):
    """(dataset, folder with city.vocab and route.map built with it)."""
    data, _ = small_map
    d = tmp_path_factory.mktemp("city")
    seq = cd.Sequence.open(str(data))
    ex = cd.LocalFeatureExtractor.create()
    desc = np.vstack([ex.extract(seq.load_image(i)).descriptors for i in range(0, len(seq), 3)])
    o = cd.VocabularyOptions()
    o.words = 256
    vocab, _ = cd.Vocabulary.train(desc, o)
    h = vocab.save_vocabulary_file(str(d / "city.vocab"))  # 8-bit by default
    assert len(h) == 16
    opt = cd.ChangeDetectorOptions()
    opt.motion_prior.database_size = 500
    opt.motion_prior.rounds = 2
    opt.motion_prior.words = 50
    det = cd.ChangeDetector(opt)
    shared = cd.Vocabulary.open_file(str(d / "city.vocab"))
    assert shared.hash == h and shared.encoding == "uint8" and shared.file_bytes == os.path.getsize(d / "city.vocab")
    det.set_vocabulary(shared)
    det.build_map(seq)
    det.save(str(d / "route.map"))
    return data, d, h


def test_map_loads_with_its_vocabulary_beside_or_by_path(city, tmp_path):
    data, d, h = city
    seq = cd.Sequence.open(str(data))
    img = seq.load_image(30)
    a = cd.ChangeDetector.load(d / "route.map")  # city.vocab found beside the map
    ra = a.detect(img)
    # Moved elsewhere without the vocabulary: give it by path (a str or a pathlib.Path).
    shutil.copy(d / "route.map", tmp_path / "route.map")
    b = cd.ChangeDetector.load(tmp_path / "route.map", vocabulary=d / "city.vocab")
    rb = b.detect(img)
    assert ra.references == rb.references
    assert np.array_equal(ra.likelihood, rb.likelihood)
    with pytest.raises(RuntimeError, match="city.vocab.*not found beside the map.*vocabulary"):
        cd.ChangeDetector.load(tmp_path / "route.map")


def test_wrong_vocabulary_names_both_files_and_hashes(city, tmp_path):
    data, d, h = city
    seq = cd.Sequence.open(str(data))
    ex = cd.LocalFeatureExtractor.create()
    o = cd.VocabularyOptions()
    o.words = 100
    other, _ = cd.Vocabulary.train(ex.extract(seq.load_image(0)).descriptors, o)
    wrong = other.save_vocabulary_file(str(tmp_path / "city.vocab"), encoding="float32")
    assert wrong != h
    with pytest.raises(RuntimeError) as e:
        cd.ChangeDetector.load(d / "route.map", vocabulary=tmp_path / "city.vocab")
    msg = str(e.value)
    assert str(d / "route.map") in msg and str(tmp_path / "city.vocab") in msg and h in msg and wrong in msg
    with pytest.raises(ValueError, match="encoding"):
        other.save_vocabulary_file(str(tmp_path / "x.vocab"), encoding="int4")


def test_pq16_vocabulary_file_is_smaller_and_maps_like_the_float_one(city, tmp_path):
    data, d, h = city
    seq = cd.Sequence.open(str(data))
    ex = cd.LocalFeatureExtractor.create()
    desc = np.vstack([ex.extract(seq.load_image(i)).descriptors for i in range(0, len(seq), 5)])
    o = cd.VocabularyOptions()
    o.words = 3000
    vocab, _ = cd.Vocabulary.train(desc, o)
    hp = vocab.save_vocabulary_file(str(tmp_path / "city_pq.vocab"), encoding="pq16")
    vocab.save_vocabulary_file(str(tmp_path / "city_u8.vocab"), encoding="uint8")
    pq = cd.Vocabulary.open_file(str(tmp_path / "city_pq.vocab"))
    assert pq.encoding == "pq16" and pq.hash == hp and len(pq) == len(vocab)
    # 16 bytes a row against 136, beside the 256 x 128 float codebook.
    assert os.path.getsize(tmp_path / "city_pq.vocab") - 256 * 128 * 4 < os.path.getsize(tmp_path / "city_u8.vocab") / 5
    # The decoded words are near the float ones, and a word's own exemplar mostly encodes to it.
    ex_pq = pq.exemplars
    assert ex_pq.shape == vocab.exemplars.shape
    err = np.linalg.norm(ex_pq - vocab.exemplars, axis=1) / np.linalg.norm(vocab.exemplars, axis=1)
    assert err.mean() < 0.35
    own = (pq.encode(ex_pq[:200]) == np.arange(200)).mean()
    assert own >= 0.8  # (measured 0.90: the descent through quantized inner nodes may leave a word)
