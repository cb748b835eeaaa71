"""BoLCF localization as a notebook user calls it: own descriptors in numpy, the
built-in extractor on real images, the map-building and localize commands."""
import json
import os
import shutil
import subprocess

import numpy as np
import pytest

import changedet as cd

ONNX = "/usr/share/libonnx-testdata/data/pytorch-converted/test_Conv2d"


def places(n_places=30, per_image=60, dim=24, seed=0):
    """Synthetic 'network features': each place has its own cluster centres."""
    rng = np.random.default_rng(seed)
    centres = rng.random((n_places, per_image, dim), dtype=np.float32)
    noisy = lambda p: (centres[p] + rng.normal(0, 0.02, centres[p].shape)).astype(np.float32)
    return centres, noisy


def test_index_from_numpy_descriptors_exact_and_fast(tmp_path):
    centres, noisy = places(per_image=40)
    train = np.concatenate([noisy(p) for p in range(30)] + [noisy(p) for p in range(30)])
    vocab, stats = cd.Vocabulary.train(train, cd.VocabularyOptions(words=2000, branching=16))
    assert len(vocab) == stats.words <= 2000 and vocab.dimension == 24
    assert stats.mean_quantization_error < 0.3  # about the 0.1 noise: 1,200 centres, 2,000 words
    assert vocab.exemplars.shape == (len(vocab), 24) and vocab.exemplars.dtype == np.float32

    index = cd.BolcfIndex(vocab)
    for p in range(30):
        index.add_descriptors(p, noisy(p))
    assert len(index) == 30 and index.frames == list(range(30))
    assert index.bytes_per_image() <= 512
    q = noisy(17)
    exact = index.query(q, top_r=5, exact=True)
    fast, st = index.query(q, top_r=5, with_stats=True)
    assert exact[0].frame == 17 and fast[0].frame == 17
    assert cd.BolcfIndex.recall(exact, fast) == 1.0
    assert not st.exact and st.searched == 30
    assert exact[0].distance == pytest.approx(index.distance(q, 17), rel=1e-6)
    assert [r.distance for r in exact] == sorted(r.distance for r in exact)

    # Loop-closure exclusion and an explicit frame mask.
    res = index.query(q, top_r=5, exclude_frame=17, exclusion=2)
    assert all(abs(r.frame - 17) > 2 for r in res) and len(res) == 5
    res = index.query(q, top_r=3, allowed_frames=[1, 2, 3, 4])
    assert {r.frame for r in res} <= {1, 2, 3, 4}
    opts = cd.QueryOptions(top_r=2, exact=True)
    assert len(index.query(q, options=opts)) == 2

    # Codes in, codes out; save and load.
    codes = vocab.encode(q)
    assert codes.dtype == np.uint32 and codes.shape == (40,)
    index.add(100, codes)
    assert index.query(q, top_r=1, exact=True)[0].frame in (17, 100)
    path = str(tmp_path / "index.cdmap")
    index.save(path)
    back = cd.BolcfIndex.load(path)
    assert len(back) == 31
    assert [r.frame for r in back.query(q, top_r=5, exact=True)] == [r.frame for r in index.query(q, top_r=5, exact=True)]
    words, dists = vocab.nearest_words(q[:4], 3)
    assert words.shape == (4, 3) and np.all(np.diff(dists, axis=1) >= 0)


def test_word_search_methods_agree_with_brute_force():
    _, noisy = places(n_places=80, per_image=60, dim=32, seed=3)
    train = np.concatenate([noisy(p) for p in range(80)])
    vocab, _ = cd.Vocabulary.train(train, cd.VocabularyOptions(words=4000))
    assert len(vocab) > 2048  # above this the nearest words are approximate
    q = noisy(5)[:20]
    true = np.argmin(((q[:, None, :] - vocab.exemplars[None]) ** 2).sum(-1), axis=1)
    for method in (cd.WordSearch.VOCABULARY_TREE, cd.WordSearch.FLANN):
        words, dists = vocab.nearest_words(q, 4, 512, method)
        assert words.shape == (20, 4) and (words[:, 0] == true).mean() >= 0.9, method
        assert np.all(np.diff(dists, axis=1) >= 0)
    index = cd.BolcfIndex(vocab)
    for p in range(80):
        index.add_descriptors(p, noisy(p))
    q = noisy(40)
    exact = index.query(q, top_r=5, exact=True)
    assert exact[0].frame == 40
    for method in (cd.WordSearch.VOCABULARY_TREE, cd.WordSearch.FLANN):
        fast = index.query(q, options=cd.QueryOptions(top_r=5, word_search=method))
        assert fast[0].frame == 40 and fast[0].distance == exact[0].distance
    o = cd.QueryOptions()
    assert o.word_search == cd.WordSearch.VOCABULARY_TREE and o.tree_checks == 192 and o.knn_words == 48
    with pytest.raises(ValueError, match="tree_checks"):
        cd.QueryOptions(tree_checks=0).check()


def test_bad_input_raises_value_error():
    _, noisy = places(n_places=3)
    vocab, _ = cd.Vocabulary.train(np.concatenate([noisy(p) for p in range(3)]), cd.VocabularyOptions(words=100))
    index = cd.BolcfIndex(vocab)
    index.add_descriptors(0, noisy(0))
    with pytest.raises(ValueError, match="already"):
        index.add_descriptors(0, noisy(1))
    with pytest.raises(ValueError):
        index.query(np.zeros((5, 7), np.float32))
    with pytest.raises(ValueError, match="top_r"):
        index.query(noisy(0), top_r=0)
    with pytest.raises(ValueError, match="word code"):
        index.add(3, [len(vocab) + 5])
    with pytest.raises(ValueError, match="NaN"):
        cd.Vocabulary.train(np.full((10, 4), np.nan, np.float32))
    with pytest.raises(ValueError, match="words"):
        cd.VocabularyOptions(words=1).check()
    with pytest.raises(RuntimeError):
        cd.BolcfIndex.load("/nonexistent/map.cdmap")


def test_extractor_and_localizer_on_real_images(shared_data, tmp_path):
    gp = shared_data / "gardenspoint-mini"
    kitti = shared_data / "kitti-vo-mini" / "KITTI_sequence_1"
    if not (gp / "ref" / "9.jpg").exists() or not kitti.is_dir():
        pytest.skip("gardenspoint-mini or KITTI data missing")
    ex = cd.LocalFeatureExtractor.create(cd.LocalFeatureOptions())
    seq = cd.Sequence.open(str(kitti))
    f = ex.extract(seq.load_image(0))
    assert f.descriptors.shape == (169, ex.dimension) and f.positions.shape == (169, 2)
    vocab, st = cd.train_vocabulary(seq, ex)
    assert st.descriptors == 169 * len(seq)
    loc = cd.BolcfLocalizer(ex.options, vocab)
    # Gardens Point through a sequence folder of its night references.
    ref = tmp_path / "ref" / "images"
    ref.mkdir(parents=True)
    for i in range(10):
        os.symlink(gp / "ref" / f"{i}.jpg", ref / f"{i:06d}.jpg")
    refs = cd.Sequence.open(str(tmp_path / "ref"))
    # The built-in grid works on gray: a map build decodes its frames gray (cv2.IMREAD_GRAYSCALE).
    # On a colour JPEG the decoder's own luma differs from the gray of its decoded colours by a
    # level or two, so the descriptors are nearly, not exactly, those of the colour image.
    assert ex.decode_flags == 0
    day = tmp_path / "day" / "images"
    day.mkdir(parents=True)
    os.symlink(gp / "query" / "0.jpg", day / "000000.jpg")  # in colour (the night frames are grey)
    day_seq = cd.Sequence.open(str(tmp_path / "day"))
    colour, grey = day_seq.load_image(0), day_seq.load_image(0, gray=True)
    assert colour.ndim == 3 and grey.ndim == 2
    d_colour, d_grey = ex.extract(colour).descriptors, ex.extract(grey).descriptors
    assert 0 < np.abs(d_grey - d_colour).max() < 0.05
    for i in range(10):
        loc.add_image(i, refs.load_image(i))
    queries = tmp_path / "query" / "images"
    queries.mkdir(parents=True)
    for i in range(10):
        os.symlink(gp / "query" / f"{i}.jpg", queries / f"{i:06d}.jpg")
    qs = cd.Sequence.open(str(tmp_path / "query"))
    top5 = sum(i in [r.frame for r in loc.localize(qs.load_image(i), top_r=5, exact=True)] for i in range(10))
    assert top5 >= 7  # chance: 5 of 10
    path = str(tmp_path / "loc.cdmap")
    loc.save(path)
    back = cd.BolcfLocalizer.load(path)
    assert back.localize(refs.load_image(4), top_r=1)[0].frame == 4


def test_dnn_extractor_with_an_onnx_model():
    if not os.path.exists(ONNX + "/model.onnx"):
        pytest.skip("libonnx-testdata missing")
    inp = cd.read_onnx_tensor(ONNX + "/test_data_set_0/input_0.pb")
    out = cd.read_onnx_tensor(ONNX + "/test_data_set_0/output_0.pb")
    assert inp.shape == (2, 3, 7, 5) and out.shape[:2] == (2, 4)
    o = cd.LocalFeatureOptions(type="dnn", model=ONNX + "/model.onnx", input_width=5, input_height=7)
    ex = cd.LocalFeatureExtractor.create(o)
    assert ex.dimension == 4
    f = ex.extract(np.full((70, 50, 3), 100, np.uint8))
    assert f.descriptors.shape == (out.shape[2] * out.shape[3], 4)
    assert np.allclose(np.linalg.norm(f.descriptors, axis=1), 1, atol=1e-4)


def test_cli_vocab_map_build_localize(cli, shared_data, tmp_path):
    k1 = shared_data / "kitti-vo-mini" / "KITTI_sequence_1"
    k2 = shared_data / "kitti-vo-mini" / "KITTI_sequence_2"
    if not k1.is_dir() or not k2.is_dir():
        pytest.skip("KITTI data missing")
    vocab = str(tmp_path / "vocab.cdvoc")
    r = subprocess.run([cli, "vocab", "train", "--sequence", str(k1), "--out", vocab, "--words", "4096"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    m = str(tmp_path / "map.cdmap")
    r = subprocess.run([cli, "map", "build", "--sequence", str(k2), "--out", m, "--vocabulary", vocab],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    info = json.loads(subprocess.run([cli, "map", "info", m, "--json", "-"], capture_output=True, text=True).stdout)
    assert info["frames"] == 51 and 0 < info["vocabulary_words"] <= 4096
    names = {s["name"] for s in info["sections"]}
    # The map references the vocabulary file (hash + name) instead of holding its words.
    assert {"bolcf.vocabulary_ref", "bolcf.index", "bolcf.extractor", "meta"} <= names
    assert "bolcf.vocabulary" not in names
    assert info["vocabulary"]["stored"] == "reference" and info["vocabulary"]["path"] == vocab
    assert info["vocabulary_bytes"] == os.path.getsize(vocab) and info["bytes"] == os.path.getsize(m)
    img = sorted((k2 / "image_l").iterdir())[20]
    r = subprocess.run([cli, "localize", "--map", m, "--image", str(img), "--top", "5", "--json", "-"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)["results"]
    assert len(res) == 5 and res[0]["frame"] == 20
    assert all(res[i]["distance"] <= res[i + 1]["distance"] for i in range(4))
    # Moved without its vocabulary: one line naming the file and how to give it; given, it works.
    moved = tmp_path / "moved"
    moved.mkdir()
    m2 = str(moved / "map.cdmap")
    shutil.copy(m, m2)
    r = subprocess.run([cli, "localize", "--map", m2, "--image", str(img)], capture_output=True, text=True)
    assert r.returncode == 1 and len(r.stderr.strip().splitlines()) == 1
    assert "vocab.cdvoc" in r.stderr and "--vocabulary" in r.stderr
    r = subprocess.run([cli, "localize", "--map", m2, "--vocabulary", vocab, "--image", str(img), "--json", "-"],
                       capture_output=True, text=True)
    assert r.returncode == 0 and json.loads(r.stdout)["results"][0]["frame"] == 20
    r = subprocess.run([cli, "map", "info", m2, "--json", "-"], capture_output=True, text=True)
    assert r.returncode == 0 and "warning" in r.stderr
    assert json.loads(r.stdout)["vocabulary"]["found"] is False
    # Without a vocabulary the map trains its own and says so.
    r = subprocess.run([cli, "map", "build", "--sequence", str(k2), "--out", m], capture_output=True, text=True)
    assert r.returncode == 0 and "trained on the map" in r.stderr
    r = subprocess.run([cli, "localize", "--map", m, "--image", str(tmp_path / "none.png")], capture_output=True, text=True)
    assert r.returncode == 1 and "none.png" in r.stderr
    r = subprocess.run([cli, "localize", "--map", m, "--image", str(img), "--top", "0"], capture_output=True, text=True)
    assert r.returncode == 2 and "top_r" in r.stderr
