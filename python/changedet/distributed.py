"""City scale on Dask (issue #18): many maps, many queries, one cluster people already run.

Thin over the serial API: every task calls the same ChangeDetector / evaluate functions a
notebook user calls, so results equal the serial ones (docs/scale.md).

- ``MapSet``: a catalogue (one JSON file) of map shards, one per route or route segment, that
  share one vocabulary file; ``MapSet.localize(image)`` searches every shard and merges the
  top-R; ``MapSet.detect(image)`` scores the image against the best shard.
- ``build_maps(client, sequences, options)``: one Dask task per route (long routes split into
  overlapping segments), the vocabulary trained once on a sample of all routes, maps written
  atomically to a storage folder; a rerun skips shards whose inputs and options are unchanged.
- ``detect_many(client, mapset, images)`` and ``evaluate_many(client, datasets)``: batches as a
  ``ResultList`` (a list of JSON objects with ``write_json_lines`` and ``to_dataframe``).
- ``python3 -m changedet.distributed evaluate|map build --scheduler ADDRESS ...``: what
  ``changedet evaluate --scheduler`` and ``changedet map build --scheduler`` hand the work to.

Shards are opened once per worker process and kept between tasks in a cache keyed by their
content hash, evicted least-recently-used beyond a memory budget. dask and distributed are
imported only where a client is used, so ``MapSet`` works without them.
"""
import collections
import contextlib
import dataclasses
import hashlib
import json
import os
import pathlib
import sys
import tempfile
import threading

from . import _changedet as _c

#: The catalogue's layout number (key "layout"); readers refuse other layouts.
CATALOGUE_LAYOUT = 1
CATALOGUE_KIND = "changedet.mapset"
#: File names build_maps writes in its storage folder.
CATALOGUE_NAME = "mapset.json"
VOCABULARY_NAME = "vocabulary.vocab"
SEGMENTS_FOLDER = "segments"
#: Worker-side shard cache budget in bytes of map files (env CHANGEDET_SHARD_CACHE_BYTES).
DEFAULT_CACHE_BYTES = 4 << 30


# ---- hashing ------------------------------------------------------------------------------

def file_sha256(path):
    """SHA-256 (hex) of a file's bytes: the content hash a catalogue records for each map."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def input_hash(path):
    """SHA-256 (hex) of a sequence's inputs: every file below a folder (names relative to it,
    links followed, sorted) or the bytes of a single file (a video or a bag). A rerun of
    build_maps rebuilds a shard only when this or its options hash changed."""
    p = pathlib.Path(path)
    if not p.exists():
        raise ValueError(f"{path}: sequence not found")
    h = hashlib.sha256()
    if p.is_file():
        h.update(file_sha256(p).encode())
        return h.hexdigest()
    for f in sorted(q for q in p.rglob("*") if q.is_file()):
        h.update(f.relative_to(p).as_posix().encode() + b"\0" + file_sha256(f).encode() + b"\n")
    return h.hexdigest()


def options_hash(options_dict, vocabulary_hash):
    """SHA-256 (hex) of what a shard's bytes depend on besides its inputs: the detector options
    (SPEC.md names), the shared vocabulary's content hash and changedet's version."""
    text = json.dumps({"options": options_dict, "vocabulary": vocabulary_hash, "version": _c.__version__},
                      sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()


# ---- options that travel to workers -------------------------------------------------------

_PLAIN = (bool, int, float, str)


def options_state(obj):
    """Every writable field of a compiled options object (ChangeDetectorOptions and the
    options structs inside it), recursively, as JSON-able values: the compiled options do not
    pickle, so they travel to workers (and into the options hash) as this dict."""
    state = {}
    for name in sorted(dir(type(obj))):
        attr = getattr(type(obj), name, None)
        if not isinstance(attr, property) or attr.fset is None:
            continue
        value = getattr(obj, name)
        if isinstance(value, _PLAIN):
            state[name] = value
        elif hasattr(type(value), "__members__"):  # a pybind11 enum
            state[name] = {"enum": value.name}
        elif isinstance(value, (list, tuple)):
            state[name] = list(value)
        else:
            state[name] = options_state(value)
    return state


def apply_options_state(obj, state):
    """Sets the fields options_state recorded on a default-made options object; returns it."""
    for name, value in state.items():
        if isinstance(value, dict) and "enum" in value:
            setattr(obj, name, type(getattr(obj, name)).__members__[value["enum"]])
        elif isinstance(value, dict):
            apply_options_state(getattr(obj, name), value)  # a reference into obj (def_readwrite)
        else:
            setattr(obj, name, value)
    return obj


def _options_to_dict(options):
    if options is None:
        options = _c.ChangeDetectorOptions()
    if isinstance(options, dict):
        return dict(options)
    if isinstance(options, _c.ChangeDetectorOptions):
        return options_state(options)
    raise ValueError(f"detector options: expected ChangeDetectorOptions or an options_state dict, got "
                     f"{type(options).__name__}")


def _options_from_dict(d):
    return apply_options_state(_c.ChangeDetectorOptions(), d)


_DETECT_FIELDS = ("exclude_frame", "exclusion", "top_r", "use_motion_prior", "scorer")


def _detect_options_to_dict(options):
    if options is None:
        return {}
    if isinstance(options, dict):
        unknown = set(options) - set(_DETECT_FIELDS)
        if unknown:
            raise ValueError(f"detect options: unknown keys {sorted(unknown)} (known: {', '.join(_DETECT_FIELDS)})")
        return dict(options)
    if isinstance(options, _c.DetectOptions):
        return {k: getattr(options, k) for k in _DETECT_FIELDS}
    raise ValueError(f"detect options: expected DetectOptions or a dict, got {type(options).__name__}")


def _detect_options_from_dict(d):
    o = _c.DetectOptions()
    for k, v in d.items():
        setattr(o, k, v)
    return o


def _detect_options(options):
    """DetectOptions from DetectOptions, a dict of its fields, or None (the defaults)."""
    if isinstance(options, _c.DetectOptions):
        return options
    return _detect_options_from_dict(_detect_options_to_dict(options))


_EVALUATION_FIELDS = ("radius_m", "max_tasks", "sweep_r", "sweep_bits", "sweep_keyframe_step", "scorers",
                      "map_sequence")


def _evaluation_options_from_dict(d):
    o = _c.EvaluationOptions()
    for k, v in (d or {}).items():
        if k not in _EVALUATION_FIELDS:
            raise ValueError(f"evaluation options: unknown key '{k}' (known: {', '.join(_EVALUATION_FIELDS)})")
        setattr(o, k, v)
    return o


# ---- the worker-side shard cache ----------------------------------------------------------

class _ShardCache:
    """Open maps of this process keyed by content hash, least recently used first; the budget
    counts map file bytes (the vocabulary is shared by all shards and not counted)."""

    def __init__(self):
        self.lock = threading.Lock()
        self.detectors = collections.OrderedDict()  # sha256 -> (detector, bytes)
        self.loads = self.hits = self.evictions = 0

    def get(self, path, sha256, vocabulary, budget):
        with self.lock:  # one load at a time: two tasks wanting one shard load it once
            if sha256 in self.detectors:
                self.detectors.move_to_end(sha256)
                self.hits += 1
                self._trim(budget)
                return self.detectors[sha256][0]
            actual = file_sha256(path)
            if actual != sha256:
                raise RuntimeError(f"{path}: content hash {actual[:16]} differs from the catalogue's "
                                   f"{sha256[:16]}: the map changed since the catalogue was written; rebuild "
                                   f"it with build_maps")
            detector = _c.ChangeDetector.load(path, vocabulary=vocabulary)
            self.detectors[sha256] = (detector, os.path.getsize(path))
            self.loads += 1
            self._trim(budget)
            return detector

    def _trim(self, budget):
        """Closes the least recently used shards until the rest fit the budget; the newest
        stays open even when it alone is larger."""
        while len(self.detectors) > 1 and self.bytes() > budget:
            self.detectors.popitem(last=False)
            self.evictions += 1

    def bytes(self):
        return sum(size for _, size in self.detectors.values())


_CACHE = _ShardCache()


def cache_info():
    """This process's shard cache: {"shards", "bytes", "loads", "hits", "evictions"}. On a
    cluster: ``client.run(changedet.distributed.cache_info)`` gives it per worker."""
    with _CACHE.lock:
        return {"shards": len(_CACHE.detectors), "bytes": _CACHE.bytes(), "loads": _CACHE.loads,
                "hits": _CACHE.hits, "evictions": _CACHE.evictions}


def _cache_budget(cache_bytes):
    if cache_bytes is not None:
        return int(cache_bytes)
    return int(os.environ.get("CHANGEDET_SHARD_CACHE_BYTES", DEFAULT_CACHE_BYTES))


def set_opencv_threads(n):
    """Threads of OpenCV's parallel loops (changedet's feature extraction, index building) in
    this process; returns the previous number. One Dask worker process per core wants 1:
    ``client.run(changedet.distributed.set_opencv_threads, 1)``, or preload this module
    (``dask-worker --preload changedet.distributed``) with CHANGEDET_OPENCV_THREADS=1."""
    import cv2
    if n < 1:
        raise ValueError(f"set_opencv_threads: expected n >= 1, got {n}")
    previous = cv2.getNumThreads()
    cv2.setNumThreads(int(n))
    return previous


def dask_setup(worker):
    """Dask's preload hook (``dask-worker --preload changedet.distributed``): applies
    CHANGEDET_OPENCV_THREADS when set."""
    threads = os.environ.get("CHANGEDET_OPENCV_THREADS")
    if threads:
        set_opencv_threads(int(threads))


# ---- the map set --------------------------------------------------------------------------

MapSetMatch = collections.namedtuple("MapSetMatch", "shard frame distance")
MapSetMatch.__doc__ = "One ranked reference of MapSet.localize: shard name, frame in that shard's map, NBNN distance."


def _write_atomically(path, data):
    """Temp file in the target's folder, fsync, rename: readers see the old file or the new
    one. `data`: str or bytes."""
    path = pathlib.Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data.encode() if isinstance(data, str) else data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


class MapSet:
    """Many map files (shards) that share one vocabulary file, described by a catalogue.

    ``MapSet.read("maps/mapset.json")`` opens a catalogue; ``localize(image)`` searches all
    shards and merges their top-R, ``detect(image)`` scores the image against the shard of the
    best match. Shards open on first use, once per process (see cache_info). The object itself
    is only the catalogue: it pickles cheaply to Dask workers."""

    def __init__(self, shards, vocabulary, root, cache_bytes=None):
        self.shards = [dict(s) for s in shards]
        self.vocabulary = dict(vocabulary)  # {"file", "hash", ...}
        self.root = str(pathlib.Path(root).resolve())
        self.cache_bytes = cache_bytes
        names = [s["name"] for s in self.shards]
        if len(set(names)) != len(names):
            raise ValueError(f"map set: shard names repeat: {sorted(n for n in set(names) if names.count(n) > 1)}")

    @classmethod
    def read(cls, path, cache_bytes=None):
        """Opens a catalogue file (paths in it are relative to its folder)."""
        path = pathlib.Path(path)
        try:
            d = json.loads(path.read_text())
        except FileNotFoundError:
            raise ValueError(f"{path}: map set catalogue not found") from None
        except json.JSONDecodeError as e:
            raise ValueError(f"{path}: not a map set catalogue: {e}") from None
        if not isinstance(d, dict) or d.get("kind") != CATALOGUE_KIND:
            raise ValueError(f"{path}: not a map set catalogue (no \"kind\": \"{CATALOGUE_KIND}\")")
        if d.get("layout") != CATALOGUE_LAYOUT:
            raise ValueError(f"{path}: catalogue layout {d.get('layout')}, this changedet reads {CATALOGUE_LAYOUT}")
        for key in ("vocabulary", "shards"):
            if key not in d:
                raise ValueError(f"{path}: catalogue without \"{key}\"")
        for s in d["shards"]:
            missing = {"name", "map", "sha256"} - set(s)
            if missing:
                raise ValueError(f"{path}: shard {s.get('name', '?')} without {sorted(missing)}")
        return cls(d["shards"], d["vocabulary"], path.parent, cache_bytes)

    def to_dict(self):
        return {"kind": CATALOGUE_KIND, "layout": CATALOGUE_LAYOUT, "vocabulary": self.vocabulary,
                "shards": self.shards}

    def write(self, path):
        """Writes the catalogue atomically (its folder must be the maps' root)."""
        _write_atomically(path, json.dumps(self.to_dict(), indent=2) + "\n")

    def __len__(self):
        return len(self.shards)

    def __repr__(self):
        frames = sum(s.get("frames", 0) for s in self.shards)
        return f"MapSet({len(self.shards)} shards, {frames} frames, vocabulary {self.vocabulary.get('hash', '?')})"

    def map_path(self, shard):
        return str(pathlib.Path(self.root) / shard["map"])

    def vocabulary_path(self):
        f = self.vocabulary.get("file")
        return str(pathlib.Path(self.root) / f) if f else None

    def shard(self, name):
        for s in self.shards:
            if s["name"] == name:
                return s
        raise ValueError(f"map set: no shard named '{name}'")

    def detector(self, name):
        """The ChangeDetector of one shard, from this process's cache."""
        s = self.shard(name)
        return _CACHE.get(self.map_path(s), s["sha256"], self.vocabulary_path(), _cache_budget(self.cache_bytes))

    def shards_near(self, point, radius_m):
        """Names of the shards whose pose bounding box, grown by radius_m, holds point (x, y, z);
        shards without a box (no poses) are always included."""
        out = []
        for s in self.shards:
            box = s.get("bbox")
            if box is None or all(box[i] - radius_m <= point[i] <= box[i + 3] + radius_m for i in range(3)):
                out.append(s["name"])
        return out

    def localize(self, image, top_r=10, options=None, shards=None):
        """The top_r map frames over all shards (or the named `shards`), best first, as
        MapSetMatch(shard, frame, distance). Distances of one vocabulary compare across shards;
        ties go to the earlier shard in the catalogue, then the lower frame."""
        if top_r < 1:
            raise ValueError(f"MapSet.localize: top_r must be >= 1, got {top_r}")
        o = _detect_options(options)
        names = [s["name"] for s in self.shards] if shards is None else list(shards)
        if not names:
            raise ValueError("MapSet.localize: no shard to search")
        order = {s["name"]: k for k, s in enumerate(self.shards)}
        matches = []
        for name in names:
            for m in self.detector(name).localize(image, top_r, o):
                matches.append(MapSetMatch(name, m.frame, m.distance))
        matches.sort(key=lambda m: (m.distance, order[m.shard], m.frame))
        return matches[:top_r]

    def detect(self, image, options=None, shards=None):
        """Localizes over the shards, then runs the shard's own detect on the best one: the
        detection as a JSON object (`changedet detect --json` keys) plus "shard" and
        "localization" (the merged top-R as {"shard", "frame", "distance"})."""
        o = _detect_options(options)
        top_r = o.top_r if o.top_r > 0 else 10
        ranked = self.localize(image, top_r, o, shards)
        if not ranked:
            raise RuntimeError("MapSet.detect: no shard returned a match for the image")
        r = self.detector(ranked[0].shard).detect(image, o)
        out = detection_to_dict(r)
        out["shard"] = ranked[0].shard
        out["localization"] = [m._asdict() for m in ranked]
        return out


def detection_to_dict(r):
    """A DetectionResult as the `changedet detect --json` object (features, regions,
    references, ms) plus scorer and image_size."""
    xy, lik, scale, ref = r.xy, r.likelihood, r.scale, r.reference_frame
    features = [{"x": float(xy[i, 0]), "y": float(xy[i, 1]), "scale": float(scale[i]),
                 "likelihood": float(lik[i]), "reference_frame": int(ref[i])} for i in range(len(r))]
    regions = [{"box": [float(v) for v in box], "score": float(score), "features": int(g.features)}
               for g, box, score in zip(r.regions, r.boxes, r.region_scores)]
    out = {"features": features, "regions": regions, "references": [int(f) for f in r.references],
           "scorer": r.scorer, "image_size": list(r.image_size), "ms": dict(r.ms)}
    if r.scorer == "verified":  # as `detect --json`: the registered reference images
        out["registered_references"] = int(r.registered_references)
        if r.registration_residual >= 0:
            out["registration_residual"] = float(r.registration_residual)
    return out


def read_image(path):
    """A query image file as the uint8 array changedet reads (colour, BGR); ValueError when
    it is missing or not an image."""
    import cv2
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise ValueError(f"{path}: cannot read the image (missing or not an image)")
    return img


# ---- results ------------------------------------------------------------------------------

class ResultList(list):
    """JSON objects, one per input, in input order: ``write_json_lines(path)`` (one object a
    line; atomic) and ``to_dataframe()`` (pandas; one row per object, nested values as JSON
    text)."""

    def json_lines(self):
        return "".join(json.dumps(r, sort_keys=True) + "\n" for r in self)

    def write_json_lines(self, path):
        if str(path) == "-":
            sys.stdout.write(self.json_lines())
        else:
            _write_atomically(path, self.json_lines())

    def to_dataframe(self):
        from .display import require_pandas
        pd = require_pandas("ResultList.to_dataframe")
        rows = [{k: (json.dumps(v) if isinstance(v, (list, dict)) else v) for k, v in r.items()} for r in self]
        return pd.DataFrame(rows)


def _gather(client, futures, progress):
    """Results of `futures` in order; Dask's own progress bar when asked (on stderr, so that a
    JSON output on stdout stays clean)."""
    if progress:
        from distributed import progress as dask_progress
        with contextlib.redirect_stdout(sys.stderr):
            dask_progress(futures)
    return client.gather(futures)


def _require_client(client, what):
    try:
        from distributed import Client
    except ImportError:
        raise RuntimeError(f"{what}: the Python package 'distributed' is not installed "
                           f"(Debian: apt-get install python3-distributed)") from None
    if not isinstance(client, Client):
        raise ValueError(f"{what}: expected a distributed.Client, got {type(client).__name__}")


# ---- batch detection ----------------------------------------------------------------------

def _detect_batch(mapset, items, options_dict):
    """Task: [(index, image or path)] -> [result]; the shards come from the worker's cache."""
    out = []
    for index, image in items:
        arr = read_image(image) if isinstance(image, (str, os.PathLike)) else image
        r = mapset.detect(arr, options_dict)
        r["index"] = index
        if isinstance(image, (str, os.PathLike)):
            r["image"] = str(image)
        out.append(r)
    return out


def detect_many(client, mapset, images, options=None, batch_size=4, progress=False):
    """MapSet.detect over many images (paths on storage the workers see, or uint8 arrays) on
    a Dask cluster, `batch_size` images a task: a ResultList in input order, each object with
    "index" (and "image" for a path). Equal to the serial ``mapset.detect`` per image."""
    _require_client(client, "detect_many")
    if not isinstance(mapset, MapSet):
        raise ValueError(f"detect_many: expected a MapSet, got {type(mapset).__name__}")
    if batch_size < 1:
        raise ValueError(f"detect_many: batch_size must be >= 1, got {batch_size}")
    images = list(images)
    options_dict = _detect_options_to_dict(options)
    items = list(enumerate(images))
    batches = [items[k:k + batch_size] for k in range(0, len(items), batch_size)]
    futures = [client.submit(_detect_batch, mapset, b, options_dict, pure=False) for b in batches]
    results = [r for batch in _gather(client, futures, progress) for r in batch]
    return ResultList(results)


# ---- batch evaluation ---------------------------------------------------------------------

def _evaluation_job(spec):
    """A dataset as {"dataset", "map", "vocabulary", "tasks", "options", "detector_options"};
    a plain path means: the dataset with its own tasks.json, a map built from it."""
    if isinstance(spec, (str, os.PathLike)):
        spec = {"dataset": str(spec)}
    if not isinstance(spec, dict) or "dataset" not in spec:
        raise ValueError(f"evaluate_many: each dataset is a folder or a dict with \"dataset\", got {spec!r}")
    known = {"dataset", "map", "vocabulary", "tasks", "options", "detector_options"}
    unknown = set(spec) - known
    if unknown:
        raise ValueError(f"evaluate_many: unknown keys {sorted(unknown)} (known: {', '.join(sorted(known))})")
    job = {k: (str(v) if isinstance(v, os.PathLike) else v) for k, v in spec.items()}
    _evaluation_options_from_dict(job.get("options"))  # bad options fail here, not on a worker
    if "detector_options" in job:
        job["detector_options"] = _options_to_dict(job["detector_options"])
    return job


def evaluate_one(job):
    """The serial evaluation of one evaluate_many job (a dict or a dataset folder): the
    ``changedet.evaluate`` report as a plain dict, with "dataset" added."""
    job = _evaluation_job(job)
    if job.get("map"):
        detector = _c.ChangeDetector.load(job["map"], vocabulary=job.get("vocabulary"))
    else:
        detector = _c.ChangeDetector(_options_from_dict(job.get("detector_options") or _options_to_dict(None)))
        if job.get("vocabulary"):
            detector.set_vocabulary(_c.Vocabulary.open_file(job["vocabulary"]))
        detector.build_map(_c.Sequence.open(job["dataset"]))
    report = _c.evaluate(detector, job["dataset"], job.get("tasks") or "",
                         _evaluation_options_from_dict(job.get("options")))
    out = dict(report)
    out["dataset"] = job["dataset"]
    return out


def evaluate_many(client, datasets, progress=False):
    """changedet.evaluate over many datasets on a Dask cluster, one task each: a ResultList
    of reports (the `changedet evaluate --json` objects plus "dataset") in input order. Each
    dataset is a folder (its tasks.json, a map built from it) or a dict {"dataset", "map",
    "vocabulary", "tasks", "options": EvaluationOptions fields, "detector_options"}."""
    _require_client(client, "evaluate_many")
    jobs = [_evaluation_job(d) for d in datasets]
    futures = [client.submit(evaluate_one, j, pure=False) for j in jobs]
    return ResultList(_gather(client, futures, progress))


# ---- parallel map building ----------------------------------------------------------------

@dataclasses.dataclass
class BuildOptions:
    """What build_maps does. `detector`: ChangeDetectorOptions (or a dict of SPEC.md names) of
    every shard; `vocabulary`: an existing vocabulary file to share (else one is trained on
    `vocabulary_sample_frames` frames spread over all routes, with the detector's
    bolcf.vocabulary options); routes longer than `segment_frames` (0 = never) become
    segments of that many frames overlapping by `segment_overlap` (sequence folders only)."""
    storage: str
    detector: object = None
    vocabulary: str = None
    vocabulary_sample_frames: int = 200
    segment_frames: int = 0
    segment_overlap: int = 20

    def check(self):
        if not self.storage:
            raise ValueError("BuildOptions.storage: the folder the maps go to is required")
        if self.vocabulary_sample_frames < 1:
            raise ValueError(f"BuildOptions.vocabulary_sample_frames must be >= 1, got {self.vocabulary_sample_frames}")
        if self.segment_frames < 0:
            raise ValueError(f"BuildOptions.segment_frames must be >= 0, got {self.segment_frames}")
        if self.segment_frames and not 0 <= self.segment_overlap < self.segment_frames:
            raise ValueError(f"BuildOptions.segment_overlap must be in [0, segment_frames), got "
                             f"{self.segment_overlap} with segment_frames {self.segment_frames}")


def segment_ranges(frames, segment_frames, overlap):
    """[(first, count)] covering frames 0..frames-1 with segments of segment_frames frames,
    consecutive ones sharing at least `overlap` frames (the last one ends at the last frame,
    so it may share more); one segment when segment_frames is 0 or not smaller than frames."""
    if segment_frames <= 0 or frames <= segment_frames:
        return [(0, frames)]
    step = segment_frames - overlap
    firsts = list(range(0, frames - segment_frames, step)) + [frames - segment_frames]
    return [(first, segment_frames) for first in firsts]


def _write_segment_folder(route, first, count, folder):
    """A sequence folder of frames [first, first+count) of `route`: links to its images, its
    poses' lines and its calib.txt. Rewritten only when it differs, so a rerun hashes the same."""
    src = pathlib.Path(route)
    images = sorted(p for p in (src / "images").iterdir() if p.suffix.lower() in (".png", ".jpg", ".jpeg"))
    folder = pathlib.Path(folder)
    (folder / "images").mkdir(parents=True, exist_ok=True)
    wanted = {p.name: p.resolve() for p in images[first:first + count]}
    for old in (folder / "images").iterdir():
        if old.name not in wanted or not old.is_symlink() or os.readlink(old) != str(wanted[old.name]):
            old.unlink()
    for name, target in wanted.items():
        link = folder / "images" / name
        if not link.is_symlink():
            link.symlink_to(target)
    if (src / "poses.txt").exists():
        lines = (src / "poses.txt").read_text().splitlines(keepends=True)[first:first + count]
        text = "".join(lines)
        if not (folder / "poses.txt").exists() or (folder / "poses.txt").read_text() != text:
            _write_atomically(folder / "poses.txt", text)
    if (src / "calib.txt").exists():
        text = (src / "calib.txt").read_text()
        if not (folder / "calib.txt").exists() or (folder / "calib.txt").read_text() != text:
            _write_atomically(folder / "calib.txt", text)


def _plan_shards(sequences, options, storage):
    """[{"name", "sequence", "route", "first_frame", "frame_count"}], one per shard."""
    plan, names = [], set()
    for seq in sequences:
        path = pathlib.Path(seq).resolve()
        if not path.exists():
            raise ValueError(f"build_maps: sequence {seq} not found")
        route = path.stem if path.is_file() else path.name
        if route in names:
            raise ValueError(f"build_maps: two routes are named '{route}' ({seq}); give them distinct folder names")
        names.add(route)
        frames = len(_c.Sequence.open(str(path)))
        ranges = segment_ranges(frames, options.segment_frames, options.segment_overlap)
        if len(ranges) == 1:
            plan.append({"name": route, "sequence": str(path), "route": route, "first_frame": 0, "frame_count": frames})
            continue
        if not (path / "images").is_dir():
            raise ValueError(f"build_maps: {seq}: {frames} frames > segment_frames {options.segment_frames}, "
                             f"but only sequence folders (with images/) are split into segments")
        for k, (first, count) in enumerate(ranges):
            name = f"{route}.{k:03d}"
            folder = storage / SEGMENTS_FOLDER / name
            _write_segment_folder(path, first, count, folder)
            plan.append({"name": name, "sequence": str(folder), "route": route, "first_frame": first,
                         "frame_count": count})
    return plan


def _sample_descriptors(sequence, stride, features_dict):
    """Task: local descriptors of every stride-th frame of a sequence, stacked."""
    import numpy as np
    options = _options_from_dict(features_dict)
    extractor = _c.LocalFeatureExtractor.create(options.bolcf.features)
    seq = _c.Sequence.open(sequence)
    # Decoded as a map build decodes them (gray for dense RootSIFT): the same descriptors.
    blocks = [extractor.extract(seq.load_image(i, gray=extractor.decode_flags == 0)).descriptors
              for i in range(0, len(seq), stride)]
    return np.vstack(blocks)


def _train_vocabulary(descriptor_blocks, options_dict, path):
    """Task: trains the shared vocabulary on all routes' samples and writes it atomically;
    returns its content hash."""
    import numpy as np
    options = _options_from_dict(options_dict)
    vocabulary, _ = _c.Vocabulary.train(np.vstack(descriptor_blocks), options.bolcf.vocabulary)
    return vocabulary.save_vocabulary_file(path, options.bolcf.features)


def pose_bbox(sequence):
    """[xmin, ymin, zmin, xmax, ymax, zmax] of a sequence's camera centres (its poses.txt or
    the poses it reads); None without poses."""
    import numpy as np
    seq = _c.Sequence.open(str(sequence))
    if not seq.has_poses():
        return None
    centres = np.array([seq.frame(i).pose.center() for i in range(len(seq))])
    return [float(v) for v in centres.min(axis=0)] + [float(v) for v in centres.max(axis=0)]


def _build_shard(shard, options_dict, vocabulary_path, vocabulary_hash, storage, previous):
    """Task: builds one shard's map into the storage folder (ChangeDetector.save writes a temp
    file beside it and renames it), unless `previous` (its catalogue entry from an earlier
    run) has the same input and options hashes and its map is intact. Returns the entry."""
    entry = dict(shard)  # with its "input_hash", computed by a task of its own
    entry["options_hash"] = options_hash(options_dict, vocabulary_hash)
    entry["map"] = shard["name"] + ".map"
    path = pathlib.Path(storage) / entry["map"]
    if (previous and previous.get("input_hash") == entry["input_hash"]
            and previous.get("options_hash") == entry["options_hash"] and path.exists()
            and file_sha256(path) == previous.get("sha256")):
        return dict(previous, skipped=True)
    detector = _c.ChangeDetector(_options_from_dict(options_dict))
    detector.set_vocabulary(_c.Vocabulary.open_file(vocabulary_path))
    stats = detector.build_map(_c.Sequence.open(shard["sequence"]))
    detector.save(str(path))
    entry.update(sha256=file_sha256(path), bytes=path.stat().st_size, frames=stats.frames,
                 keyframes=stats.keyframes, bbox=pose_bbox(shard["sequence"]), skipped=False)
    return entry


def _remove_leftover_temp_files(storage, names):
    """Temp files of our maps that a killed worker left (ChangeDetector.save names them
    <map>.tmp.<pid>.<n>); called once every task is done, so no writer of this job is alive."""
    removed = []
    for name in names:
        for tmp in pathlib.Path(storage).glob(f"{name}.map.tmp.*"):
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()
                removed.append(tmp.name)
    return removed


def build_maps(client, sequences, options, progress=False):
    """Builds one map per route (or route segment) on a Dask cluster into options.storage and
    writes its catalogue there (mapset.json); returns the MapSet. The vocabulary is trained
    once (or options.vocabulary is copied in) and shared by every map. A rerun rebuilds only
    the shards whose input files or options changed (their entries carry "skipped": true)."""
    _require_client(client, "build_maps")
    if not isinstance(options, BuildOptions):
        raise ValueError(f"build_maps: expected BuildOptions, got {type(options).__name__}")
    options.check()
    sequences = [str(s) for s in sequences]
    if not sequences:
        raise ValueError("build_maps: no sequences given")
    storage = pathlib.Path(options.storage).resolve()
    storage.mkdir(parents=True, exist_ok=True)
    detector_dict = _options_to_dict(options.detector)
    _options_from_dict(detector_dict).check()  # bad options fail here, not on a worker
    catalogue = storage / CATALOGUE_NAME
    previous = MapSet.read(catalogue) if catalogue.exists() else None
    plan = _plan_shards(sequences, options, storage)
    # Input hashes on the workers (they read every image once; the client may be a laptop).
    hashes = client.gather([client.submit(input_hash, s["sequence"], pure=False) for s in plan])
    for shard, h in zip(plan, hashes):
        shard["input_hash"] = h

    vocabulary_path = storage / VOCABULARY_NAME
    if options.vocabulary:
        hash_of_given = _c.Vocabulary.open_file(str(options.vocabulary)).hash
        if not vocabulary_path.exists() or _c.Vocabulary.open_file(str(vocabulary_path)).hash != hash_of_given:
            _write_atomically(vocabulary_path, pathlib.Path(options.vocabulary).read_bytes())
        vocabulary = {"file": VOCABULARY_NAME, "hash": hash_of_given, "given": str(options.vocabulary)}
    else:
        # The sample: every stride-th frame of every route, the stride such that about
        # vocabulary_sample_frames frames are taken in all.
        total = sum(len(_c.Sequence.open(r)) for r in sequences)
        stride = max(1, total // options.vocabulary_sample_frames)
        sample_key = hashlib.sha256(json.dumps(
            {"shards": [s["input_hash"] for s in plan], "stride": stride, "options": detector_dict,
             "version": _c.__version__}, sort_keys=True).encode()).hexdigest()
        old = previous.vocabulary if previous else {}
        if old.get("sample_key") == sample_key and vocabulary_path.exists() and \
                _c.Vocabulary.open_file(str(vocabulary_path)).hash == old.get("hash"):
            vocabulary = old
        else:
            blocks = [client.submit(_sample_descriptors, r, stride, detector_dict, pure=False) for r in sequences]
            h = client.submit(_train_vocabulary, blocks, detector_dict, str(vocabulary_path), pure=False).result()
            vocabulary = {"file": VOCABULARY_NAME, "hash": h, "sample_key": sample_key, "sample_stride": stride}

    old_entries = {s["name"]: s for s in previous.shards} if previous else {}
    futures = [client.submit(_build_shard, s, detector_dict, str(vocabulary_path), vocabulary["hash"], str(storage),
                             old_entries.get(s["name"]), pure=False) for s in plan]
    entries = _gather(client, futures, progress)
    _remove_leftover_temp_files(storage, [s["name"] for s in plan])
    mapset = MapSet([{k: v for k, v in e.items() if k != "skipped"} for e in entries], vocabulary, storage)
    mapset.write(catalogue)
    mapset.skipped = [e["name"] for e in entries if e["skipped"]]  # what this run did not rebuild
    return mapset


# ---- command line: python3 -m changedet.distributed ---------------------------------------

class _UsageError(Exception):
    """Bad command-line usage: exit 2 (INTERFACES.md)."""


class _Parser:
    """argparse with the CLI's conventions: one stderr line and exit 2 on bad usage."""

    def __init__(self, prog, description):
        import argparse

        class OneLineParser(argparse.ArgumentParser):
            def error(self, message):
                raise _UsageError(message)

        self.parser = OneLineParser(prog=prog, description=description)

    def __getattr__(self, name):
        return getattr(self.parser, name)


def _split_list(text):
    return [t for t in text.split(",") if t] if text else []


def _int_list(text, option):
    try:
        return [int(t) for t in _split_list(text)]
    except ValueError:
        raise _UsageError(f"{option}: expected a comma-separated list of integers, got '{text}'") from None


def _connect(address):
    try:
        from distributed import Client
    except ImportError:
        raise RuntimeError("the Python package 'distributed' is not installed (Debian: apt-get install "
                           "python3-distributed python3-dask)") from None
    try:
        return Client(address, timeout="10s")
    except (OSError, TimeoutError) as e:
        raise RuntimeError(f"--scheduler {address}: cannot reach the Dask scheduler: {e}") from None


def _detector_options_arg(config):
    return options_state(_c.ChangeDetectorOptions.read(config)) if config else None


def _evaluate_command(argv):
    p = _Parser("changedet evaluate", "runs the paper's protocol on datasets as tasks of a Dask cluster")
    p.add_argument("--scheduler", required=True, metavar="ADDRESS", help="the Dask scheduler, e.g. tcp://host:8786")
    p.add_argument("--dataset", required=True, metavar="DIR[,DIR...]", help="dataset folders (one task each)")
    p.add_argument("--map", metavar="MAP[,MAP...]", help="one map per dataset (else built from the dataset)")
    p.add_argument("--vocabulary", metavar="FILE", help="vocabulary file of the maps (or to build with)")
    p.add_argument("--tasks", metavar="FILE", help="tasks file (one dataset only; default DIR/tasks.json)")
    p.add_argument("--config", metavar="YAML", help="parameters with SPEC.md names for maps built here")
    p.add_argument("--json", metavar="FILE", help="one dataset: its report; several: {\"reports\": [...]} ('-' = stdout)")
    p.add_argument("--json-lines", metavar="FILE", help="one report per line, in --dataset order ('-' = stdout)")
    p.add_argument("--max-tasks", type=int, metavar="N")
    p.add_argument("--radius", type=float, metavar="M", help="metres for a correct localization (default 10)")
    p.add_argument("--sweep-r", metavar="L")
    p.add_argument("--sweep-bits", metavar="L")
    p.add_argument("--sweep-keyframe-step", metavar="L")
    p.add_argument("--scorers", metavar="L")
    a = p.parse_args(argv)
    datasets, maps = _split_list(a.dataset), _split_list(a.map)
    if maps and len(maps) != len(datasets):
        raise _UsageError(f"--map: {len(maps)} maps for {len(datasets)} datasets (give one per dataset)")
    if a.tasks and len(datasets) != 1:
        raise _UsageError("--tasks: only with a single --dataset")
    options = {}
    if a.max_tasks is not None:
        options["max_tasks"] = a.max_tasks
    if a.radius is not None:
        if a.radius <= 0:
            raise _UsageError("--radius must be > 0")
        options["radius_m"] = a.radius
    for flag, key in (("sweep_r", "sweep_r"), ("sweep_bits", "sweep_bits"), ("sweep_keyframe_step", "sweep_keyframe_step")):
        if getattr(a, flag):
            options[key] = _int_list(getattr(a, flag), "--" + flag.replace("_", "-"))
    if a.scorers:
        options["scorers"] = _split_list(a.scorers)
    detector_options = _detector_options_arg(a.config)
    jobs = []
    for k, d in enumerate(datasets):
        job = {"dataset": d, "options": options}
        if maps:
            job["map"] = maps[k]
        for key, value in (("vocabulary", a.vocabulary), ("tasks", a.tasks), ("detector_options", detector_options)):
            if value:
                job[key] = value
        jobs.append(job)
    client = _connect(a.scheduler)
    try:
        reports = evaluate_many(client, jobs, progress=sys.stderr.isatty())
    finally:
        client.close()
    if a.json_lines:
        reports.write_json_lines(a.json_lines)
    if a.json:
        text = json.dumps(reports[0] if len(reports) == 1 else {"reports": list(reports)}, indent=2) + "\n"
        sys.stdout.write(text) if a.json == "-" else _write_atomically(a.json, text)
    if not a.json and not a.json_lines:
        for r in reports:
            top1 = r.get("localization", {}).get("top1")
            print(f"{r['dataset']}: {r['tasks']} tasks, {r['boxes']} boxes, IAIR {r['iair']:.3g}, top-1 {top1}")
    return 0


def _map_build_command(argv):
    p = _Parser("changedet map build", "builds one map per route as tasks of a Dask cluster, with a map set catalogue")
    p.add_argument("--scheduler", required=True, metavar="ADDRESS", help="the Dask scheduler, e.g. tcp://host:8786")
    p.add_argument("--sequence", required=True, metavar="SEQ[,SEQ...]", help="routes (folders the workers see)")
    p.add_argument("--out", required=True, metavar="DIR", help="storage folder: maps, vocabulary.vocab, mapset.json")
    p.add_argument("--vocabulary", metavar="FILE", help="a vocabulary file to share (else trained on a sample of all routes)")
    p.add_argument("--config", metavar="YAML", help="parameters with SPEC.md names")
    p.add_argument("--vocabulary-sample-frames", type=int, default=200, metavar="N")
    p.add_argument("--segment-frames", type=int, default=0, metavar="N", help="split longer routes (0 = never)")
    p.add_argument("--segment-overlap", type=int, default=20, metavar="N")
    a = p.parse_args(argv)
    options = BuildOptions(storage=a.out, detector=_detector_options_arg(a.config), vocabulary=a.vocabulary,
                           vocabulary_sample_frames=a.vocabulary_sample_frames, segment_frames=a.segment_frames,
                           segment_overlap=a.segment_overlap)
    try:
        options.check()
    except ValueError as e:
        raise _UsageError(str(e)) from None
    client = _connect(a.scheduler)
    try:
        mapset = build_maps(client, _split_list(a.sequence), options, progress=sys.stderr.isatty())
    finally:
        client.close()
    for s in mapset.shards:
        how = "unchanged" if s["name"] in mapset.skipped else "built"
        print(f"{mapset.map_path(s)}: {how}, {s['frames']} frames, {s['bytes']} bytes")
    print(f"{pathlib.Path(mapset.root) / CATALOGUE_NAME}: {len(mapset)} shards")
    return 0


def main(argv=None):
    """`python3 -m changedet.distributed evaluate|map build ...`; returns the exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    commands = {("evaluate",): _evaluate_command, ("map", "build"): _map_build_command}
    for words, run in commands.items():
        if tuple(argv[:len(words)]) == words:
            name = "changedet " + " ".join(words)
            try:
                return run(argv[len(words):])
            except _UsageError as e:
                print(f"{name}: {e}", file=sys.stderr)
                return 2
            except SystemExit as e:  # --help
                return e.code or 0
            except (ValueError, RuntimeError, OSError) as e:
                print(f"{name}: error: {' '.join(str(e).split())}", file=sys.stderr)
                return 1
    print("usage: python3 -m changedet.distributed (evaluate | map build) --scheduler ADDRESS ... "
          "(see docs/scale.md)", file=sys.stderr)
    return 2


if __name__ == "__main__":
    # Run as `-m`, this file is a second module named __main__; the tasks must be the functions
    # of changedet.distributed (the module workers import, with its shard cache), not copies.
    from changedet.distributed import main as _main
    sys.exit(_main())
