"""How changedet objects show themselves: __repr__ for printing, _repr_png_ / _repr_html_ for
Jupyter, and to_dataframe() (pandas, imported only when called).

    r = detector.detect(image)     # in a notebook cell: the overlay with its regions
    detector                       # a summary card: frames, keyframes, words, bytes, parameters
    r.to_dataframe()               # one row per feature

Also usable directly: overlay_image(result, image) gives the RGB overlay as a numpy array and
png_bytes(rgb) encodes any uint8 image as PNG (zlib only, no imaging library needed).
"""
import html
import os
import struct
import zlib

import numpy as np

#: Columns of DetectionResult.to_dataframe(), in order.
DETECTION_COLUMNS = ("x", "y", "scale", "likelihood", "reference_frame", "false_alarm")

REGION_COLOUR = (255, 0, 255)  # RGB: magenta, numbered boxes around the change regions


def require_pandas(what):
    """Imports pandas, or raises an ImportError that says which Debian package to install."""
    try:
        import pandas
    except ImportError as e:
        raise ImportError(f"{what} needs pandas: install the Debian package python3-pandas "
                          "(apt-get install python3-pandas)") from e
    return pandas


# ---- PNG -----------------------------------------------------------------------------------

def png_bytes(image):
    """PNG file bytes of a uint8 image: (H, W) gray, (H, W, 3) RGB or (H, W, 4) RGBA."""
    a = np.ascontiguousarray(image)
    if a.dtype != np.uint8:
        raise ValueError(f"png_bytes: expected a uint8 image, got dtype {a.dtype}")
    if a.ndim == 3 and a.shape[2] == 1:
        a = a[:, :, 0]
    colour_types = {2: 0, 3: {3: 2, 4: 6}}
    if a.ndim not in colour_types or (a.ndim == 3 and a.shape[2] not in (3, 4)) or a.size == 0:
        raise ValueError(f"png_bytes: expected shape (H, W) or (H, W, 1|3|4), got {a.shape}")
    h, w = a.shape[:2]
    colour = 0 if a.ndim == 2 else colour_types[3][a.shape[2]]
    rows = a.reshape(h, -1)
    raw = np.concatenate([np.zeros((h, 1), np.uint8), rows], axis=1).tobytes()  # filter 0 per row

    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, colour, 0, 0, 0)) +
            chunk(b"IDAT", zlib.compress(raw, 6)) + chunk(b"IEND", b""))


# ---- regions (DetectionResult.regions: ChangeRegion objects, best first) -----------------

def box_coords(box):
    """[x0, y0, x1, y1] of a Box or of any 4-sequence."""
    if hasattr(box, "x0"):
        return [float(box.x0), float(box.y0), float(box.x1), float(box.y1)]
    x0, y0, x1, y1 = box
    return [float(x0), float(y0), float(x1), float(y1)]


def result_regions(result):
    """The result's change regions (DetectionResult.regions: ChangeRegion with .box, .score,
    .features, the member count, and .false_alarm) as dicts {box, score, features, false_alarm
    (NaN when uncalibrated)}, best first; [] when the
    result has none. Objects with the same attributes (features a count or a list) work too."""
    out = []
    for reg in getattr(result, "regions", None) or []:
        features = getattr(reg, "features", [])
        fa = float(getattr(reg, "false_alarm", -1))
        out.append({"box": box_coords(reg.box), "score": float(getattr(reg, "score", float("nan"))),
                    "features": len(features) if hasattr(features, "__len__") else int(features),
                    "false_alarm": fa if fa >= 0 else float("nan")})
    return out


def _draw_box(rgb, box, colour, width=2):
    h, w = rgb.shape[:2]
    x0, y0, x1, y1 = (int(round(v)) for v in box)
    x0, x1 = max(0, min(x0, w - 1)), max(0, min(x1 - 1, w - 1))
    y0, y1 = max(0, min(y0, h - 1)), max(0, min(y1 - 1, h - 1))
    if x1 < x0 or y1 < y0:
        return
    rgb[y0:min(y0 + width, y1 + 1), x0:x1 + 1] = colour
    rgb[max(y1 - width + 1, y0):y1 + 1, x0:x1 + 1] = colour
    rgb[y0:y1 + 1, x0:min(x0 + width, x1 + 1)] = colour
    rgb[y0:y1 + 1, max(x1 - width + 1, x0):x1 + 1] = colour


def overlay_image(result, image=None, regions=True, gt_boxes=(), max_regions=5):
    """RGB uint8 overlay of a DetectionResult: changedet.render_overlay's heatmap of the
    likelihoods of change on the query image, its ten most likely features as circles,
    gt_boxes (Box or [x0, y0, x1, y1]) in white and, unless regions=False, the result's best
    max_regions change regions as magenta boxes numbered by rank (render_overlay draws
    DetectionResult.regions; regions of other objects with .box are drawn here in the same
    colour, unnumbered). image defaults to the one detect() kept on the result."""
    from . import _changedet as _c

    if image is None:
        image = getattr(result, "image", None)
    if image is None:
        raise ValueError("overlay_image: no image (pass the query image; detect() keeps it as result.image)")
    boxes = [b if hasattr(b, "x0") else _c.Box(*box_coords(b)) for b in gt_boxes]
    regs = list(getattr(result, "regions", None) or []) if regions else []
    regs = regs[:max_regions]
    native = [g for g in regs if isinstance(g, _c.ChangeRegion)]
    o = _c.OverlayOptions()
    o.regions = len(native)
    bgr = _c.render_overlay(np.asarray(image), list(result.features), boxes, o, regions=native)
    rgb = np.ascontiguousarray(bgr[:, :, ::-1]) if bgr.ndim == 3 else np.repeat(bgr[:, :, None], 3, axis=2)
    if len(native) < len(regs):
        for g in regs:
            if not isinstance(g, _c.ChangeRegion):
                _draw_box(rgb, box_coords(g.box), REGION_COLOUR)
    return rgb


# ---- DetectionResult -------------------------------------------------------------------------

def _ms_text(ms):
    return ", ".join(f"{k} {v:.0f} ms" for k, v in ms.items() if k != "total")


def detection_repr(r):
    n = len(r)
    parts = [f"{n} features"]
    if n:
        lk = r.likelihood
        i = int(np.argmax(lk))
        xy = r.xy[i]
        parts.append(f"max likelihood {lk[i]:.3g} at ({xy[0]:.0f}, {xy[1]:.0f})")
    refs = list(r.references)
    parts.append(f"references {refs[:10]}{'...' if len(refs) > 10 else ''}")
    if hasattr(r, "regions"):
        parts.append(f"{len(r.regions)} regions")
    if hasattr(r, "scorer"):
        parts.append(f"scorer {r.scorer}")
    if r.ms:
        parts.append(_ms_text(r.ms))
    return f"DetectionResult({', '.join(parts)})"


def detection_png(r):
    """The overlay as PNG bytes; None (plain repr) when the result has no image or no features."""
    if getattr(r, "image", None) is None or len(r) == 0:
        return None
    return png_bytes(overlay_image(r))


def detection_dataframe(r):
    """One row per query feature: x, y (query pixels), scale, likelihood of change, the map
    frame that explained it best (reference_frame, -1 when none) and the calibrated
    false-alarm rate (NaN on a map without calibration)."""
    pd = require_pandas("DetectionResult.to_dataframe()")
    xy = r.xy
    fa = np.asarray(getattr(r, "false_alarm", []), dtype=np.float32)
    if fa.shape != (len(xy),):
        fa = np.full(len(xy), np.nan, dtype=np.float32)
    return pd.DataFrame({"x": xy[:, 0], "y": xy[:, 1], "scale": r.scale, "likelihood": r.likelihood,
                         "reference_frame": r.reference_frame, "false_alarm": fa}, columns=list(DETECTION_COLUMNS))


def regions_dataframe(r):
    """One row per change region, best first: x0, y0, x1, y1 (query pixels, x1/y1 exclusive),
    score, features (member count), false_alarm (its best member's calibrated rate; NaN on a map
    without calibration); an empty frame when the result has no regions."""
    pd = require_pandas("DetectionResult.regions_dataframe()")
    rows = [dict(zip(("x0", "y0", "x1", "y1"), g["box"]), score=g["score"], features=g["features"],
                 false_alarm=g["false_alarm"]) for g in result_regions(r)]
    return pd.DataFrame(rows, columns=["x0", "y0", "x1", "y1", "score", "features", "false_alarm"])


# ---- ChangeDetector --------------------------------------------------------------------------

def _size_text(n):
    for unit in ("B", "KB", "MB", "GB"):
        if n < 1024 or unit == "GB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024.0


def detector_summary(d):
    """What the map holds, as a dict: frames, keyframes, vocabulary_words, motion_words,
    image_size, file, bytes, sections [(name, bytes)] (file, bytes, sections: once saved or
    loaded), and parameters (the options in SPEC.md names)."""
    from . import _changedet as _c

    s = {"frames": len(d), "keyframes": len(d.keyframes()), "vocabulary_words": d.vocabulary_words,
         "motion_words": d.motion_words, "image_size": tuple(d.image_size), "file": getattr(d, "path", None),
         "bytes": None, "sections": [], "parameters": d.options.to_dict()}
    stats = getattr(d, "build_stats", None)
    if stats is not None:
        s["anomaly_frames"] = stats.anomaly_frames
        s["build_s"] = stats.ms.get("total", 0.0) / 1000.0
    if s["file"] and os.path.exists(s["file"]):
        s["bytes"] = os.path.getsize(s["file"])
        try:
            s["sections"] = [(name, size) for name, size in _c.MapFileReader(s["file"]).sections()]
        except Exception:  # a file changed behind our back: the card still shows the rest
            s["sections"] = []
    return s


def detector_repr(d):
    if not d.has_map():
        return "ChangeDetector(no map)"
    s = detector_summary(d)
    w, h = s["image_size"]
    text = (f"ChangeDetector({s['frames']} frames, {s['keyframes']} keyframes, {s['vocabulary_words']} vocabulary "
            f"words, {s['motion_words']} motion words, {w}x{h}")
    if s["bytes"] is not None:
        text += f", {os.path.basename(s['file'])} {_size_text(s['bytes'])}"
    return text + ")"


def _table(rows, header=None):
    out = ["<table style='border-collapse:collapse'>"]
    if header:
        out.append("<tr>" + "".join(f"<th style='text-align:left;padding:1px 8px'>{html.escape(str(h))}</th>"
                                    for h in header) + "</tr>")
    for row in rows:
        out.append("<tr>" + "".join(f"<td style='text-align:left;padding:1px 8px'>{c}</td>" for c in row) + "</tr>")
    out.append("</table>")
    return "".join(out)


def _esc(v):
    return html.escape(str(v))


def detector_html(d):
    if not d.has_map():
        return "<b>ChangeDetector</b>: no map (call build_map or ChangeDetector.load)"
    s = detector_summary(d)
    w, h = s["image_size"]
    rows = [("frames", s["frames"]), ("keyframes", s["keyframes"]),
            ("vocabulary words (BoLCF)", s["vocabulary_words"]), ("motion words (prior)", s["motion_words"]),
            ("image size", f"{w}&times;{h}")]
    if "anomaly_frames" in s:
        rows.append(("anomaly ego-motion frames", s["anomaly_frames"]))
        rows.append(("build time", f"{s['build_s']:.1f} s"))
    if s["bytes"] is not None:
        rows.append(("file", _esc(s["file"])))
        rows.append(("bytes", f"{s['bytes']:,} ({_size_text(s['bytes'])})"))
    else:
        rows.append(("bytes", "not saved yet (save() to see the size per section)"))
    parts = ["<div><b>ChangeDetector</b>", _table([(_esc(k), v) for k, v in rows])]
    if s["sections"]:
        parts.append("<details><summary>sections</summary>" +
                     _table([(_esc(n), f"{b:,}") for n, b in s["sections"]], ("section", "bytes")) + "</details>")
    params = s["parameters"]
    parts.append("<details><summary>parameters</summary>" +
                 _table([(_esc(k), _esc(v)) for k, v in sorted(params.items())], ("name", "value")) + "</details>")
    parts.append("</div>")
    return "".join(parts)


# ---- small classes ---------------------------------------------------------------------------

def fields_repr(obj):
    """ClassName(field=value, ...) over the object's readable properties."""
    cls = type(obj)
    names = sorted(n for n in dir(cls) if not n.startswith("_") and isinstance(getattr(cls, n, None), property))
    parts = []
    for n in names:
        try:
            v = getattr(obj, n)
        except Exception:  # a property that needs a map, say
            continue
        parts.append(f"{n}={v!r}")
    return f"{cls.__name__}({', '.join(parts)})"


def options_repr(o):
    """ChangeDetectorOptions in SPEC.md names (what to_dict() and options files use)."""
    body = ", ".join(f"{k}={v!r}" for k, v in sorted(o.to_dict().items()))
    return f"ChangeDetectorOptions({body})"


def build_stats_repr(s):
    ms = s.ms
    extra = f", {ms['total'] / 1000:.1f} s" if "total" in ms else ""
    skipped = f", {len(s.skipped_frames)} skipped" if s.skipped_frames else ""
    return (f"MapBuildStats(frames={s.frames}, keyframes={s.keyframes}, anomaly_frames={s.anomaly_frames}, "
            f"odometry_failures={s.odometry_failures}, motion_words={s.motion_words}, "
            f"vocabulary_words={s.vocabulary_words}{skipped}{extra})")


def sequence_repr(s):
    k = s.intrinsics()
    cam = f", fx={k.fx:.1f}" if k is not None else ""
    return (f"Sequence(kind={s.kind!r}, path={s.path!r}, {len(s)} frames"
            f"{', poses' if s.has_poses() else ''}{cam})")


def install(module):
    """Attaches the reprs and display hooks to the compiled classes."""
    c = module
    c.DetectionResult.__repr__ = detection_repr
    c.DetectionResult._repr_png_ = detection_png
    c.DetectionResult.to_dataframe = detection_dataframe
    c.DetectionResult.regions_dataframe = regions_dataframe
    c.DetectionResult.overlay = overlay_image
    c.ChangeDetector.__repr__ = detector_repr
    c.ChangeDetector._repr_html_ = detector_html
    c.ChangeDetector.summary = detector_summary
    c.ChangeDetectorOptions.__repr__ = options_repr
    c.MapBuildStats.__repr__ = build_stats_repr
    c.Sequence.__repr__ = sequence_repr
    # Every other options/stats class without a repr of its own: its fields.
    spaces = [c] + [getattr(c, n) for n in dir(c) if type(getattr(c, n)).__name__ == "module"]
    for space in spaces:
        for name in dir(space):
            cls = getattr(space, name)
            if (isinstance(cls, type) and name.endswith(("Options", "Stats")) and "__repr__" not in cls.__dict__
                    and cls.__module__.startswith("changedet")):
                cls.__repr__ = fields_repr
