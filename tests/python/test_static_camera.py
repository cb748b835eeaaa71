"""A static camera (real video, ../shared/data/sbi2015-mini) as a notebook user meets it: the map
notices it is one viewpoint and keeps a background model, detect's regions are the objects that
are not part of the static scene, and the model itself can be looked at."""
import shutil

import numpy as np
import pytest

import changedet as cd

cv2 = pytest.importorskip("cv2", reason="python3-opencv reads the ground-truth masks")


@pytest.fixture(scope="module")
def highway(tmp_path_factory, request):
    from conftest import SHARED
    seq = SHARED / "sbi2015-mini" / "HighwayII"
    if not seq.is_dir():
        pytest.skip(f"test data not found at {seq}")
    frames = sorted((seq / "input").glob("in*.png"))
    half = len(frames) // 2
    root = tmp_path_factory.mktemp("highway2")
    (root / "images").mkdir()
    for i, f in enumerate(frames[:half]):
        shutil.copy(f, root / "images" / f"{i:06d}.png")
    queries = []
    for f in frames[half:]:
        mask = cv2.imread(str(seq / "groundtruth" / ("gt" + f.stem[2:] + ".png")), cv2.IMREAD_GRAYSCALE)
        n, _, stats, _ = cv2.connectedComponentsWithStats((mask == 255).astype(np.uint8), connectivity=8)
        boxes = [(x, y, x + w, y + h) for x, y, w, h, a in stats[1:] if a >= 16]
        queries.append((cv2.imread(str(f)), boxes))
    options = cd.ChangeDetectorOptions()
    options.egomotion.keyframe_step = 1  # 25 map frames: every one a reference
    det = cd.ChangeDetector(options)
    stats = det.build_map(cd.Sequence.open(str(root)))
    return det, stats, queries, root


def iou(a, b):
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0


def test_the_map_keeps_a_background_model(highway, tmp_path):
    det, stats, _, _ = highway
    assert stats.background_model
    model = det.background_model
    assert model is not None and model.image_size == (320, 240)
    assert model.median.dtype == np.uint8 and model.median.shape == (240, 320)
    assert model.spread.dtype == np.float32 and model.spread.shape == (240, 320)
    assert "BackgroundModel 320x240" in repr(model)
    det.save(str(tmp_path / "highway.map"))
    loaded = cd.ChangeDetector.load(str(tmp_path / "highway.map"))
    assert np.array_equal(loaded.background_model.median, model.median)


def test_regions_are_the_cars(highway):
    det, _, queries, _ = highway
    hits = shown = 0
    for image, boxes in queries[::4]:
        r = det.detect(image)
        assert r.boxes.shape == (len(r.regions), 4)
        for box in r.boxes[:3]:
            shown += 1
            hits += max((iou(box, b) for b in boxes), default=0.0) >= 0.3
    # Measured: most of the top-3 regions are cars (docs/quality.md: region AP30 0.79 on this set).
    assert shown > 0 and hits / shown >= 0.5, (hits, shown)


def test_evidence_and_options(highway):
    det, _, queries, _ = highway
    image, boxes = queries[0]
    e = det.background_model.evidence(image)
    assert e.dtype == np.float32 and e.shape == image.shape[:2]
    inside = max(e[y0:y1, x0:x1].max() for x0, y0, x1, y1 in boxes)
    assert inside > 3 * np.median(e)
    o = cd.BackgroundModelOptions()
    o.noise_floor = 0
    with pytest.raises(ValueError, match="noise_floor"):
        det.background_model.evidence(image, o)
    # A moving camera's frames make no model.
    moving = [np.roll(image, 40 * k, axis=1) for k in range(5)]
    assert cd.BackgroundModel.create(moving) is None
    with pytest.raises(ValueError, match="at least 2 frames"):
        cd.BackgroundModel.create([image])
