"""matplotlib helpers (matplotlib is imported when a function is called, not before).

    import changedet.plot as cplot
    ax = cplot.overlay(result)                # features coloured by likelihood of change, best regions
    ax = cplot.regions(result)                # the change regions with their scores
    fig = cplot.fig_g(report)                 # the paper's Fig. G from an EvaluationReport
    ax = cplot.stream(frames, detector)       # the stream's posterior along the map, frame by frame
    ax = cplot.posterior(stream, detector)    # the stream's belief over the map now

Each returns the matplotlib Axes (or Figure) so that it can be styled further; pass ax= to
draw into an existing one. `image` defaults to the query image detect() kept on the result.
Images are BGR (OpenCV order, as changedet reads them) or gray.
"""
import json

import numpy as np

from . import display


def _plt():
    try:
        import matplotlib.pyplot as plt
    except ImportError as e:
        raise ImportError("changedet.plot needs matplotlib: install the Debian package python3-matplotlib") from e
    return plt


def _axes(ax, image=None):
    plt = _plt()
    if ax is not None:
        return ax
    if image is not None:
        h, w = image.shape[:2]
        _, ax = plt.subplots(figsize=(7.0, 7.0 * h / max(w, 1)))
    else:
        _, ax = plt.subplots()
    return ax


def _image_of(result, image):
    image = getattr(result, "image", None) if image is None else image
    if image is None:
        raise ValueError("no image: pass the query image (detect() keeps it as result.image)")
    return np.asarray(image)


def _show_image(ax, image):
    if image.ndim == 2 or image.shape[2] == 1:
        ax.imshow(image.reshape(image.shape[:2]), cmap="gray")
    else:
        ax.imshow(image[:, :, 2::-1])  # BGR(A) -> RGB
    ax.set_axis_off()


def _boxes(ax, boxes, colour, lw=1.5, labels=None):
    plt = _plt()
    for i, b in enumerate(boxes):
        x0, y0, x1, y1 = display.box_coords(b)
        ax.add_patch(plt.Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, ec=colour, lw=lw))
        if labels is not None:
            ax.text(x0, y0 - 2, labels[i], color=colour, fontsize=8, va="bottom")


def overlay(result, image=None, ax=None, gt_boxes=(), colorbar=True, s=10, cmap="inferno", regions=5):
    """The query image with every feature as a dot coloured by its likelihood of change (the
    most likely drawn last), ground-truth boxes (Box or [x0, y0, x1, y1]) in green and the
    result's best `regions` change regions (DetectionResult.regions, best first; 0: none) as
    magenta boxes numbered by rank. Returns the Axes."""
    image = _image_of(result, image)
    ax = _axes(ax, image)
    _show_image(ax, image)
    if len(result):
        lk = result.likelihood
        order = np.argsort(lk)
        xy = result.xy[order]
        sc = ax.scatter(xy[:, 0], xy[:, 1], c=lk[order], s=s, cmap=cmap, vmin=0.0, vmax=max(1e-6, float(lk.max())))
        if colorbar:
            ax.figure.colorbar(sc, ax=ax, fraction=0.035, pad=0.02, label="likelihood of change")
    _boxes(ax, gt_boxes, "lime")
    regs = display.result_regions(result)[:max(0, int(regions))]
    _boxes(ax, [g["box"] for g in regs], "magenta", lw=1.5, labels=[str(k + 1) for k in range(len(regs))])
    title = f"{len(result)} features"
    if regs:
        title += f", best {len(regs)} regions (magenta)"
    ax.set_title(title + (" (green: ground truth)" if len(gt_boxes) else ""))
    return ax


def regions(result, image=None, ax=None, gt_boxes=(), top=None):
    """The query image with the result's change regions (DetectionResult.regions, magenta,
    labelled with rank and score, best first) and ground-truth boxes in green; top= keeps the
    best few. Draws only the image, with a note in the title, for an object without
    `regions`. Returns the Axes."""
    image = _image_of(result, image)
    ax = _axes(ax, image)
    _show_image(ax, image)
    _boxes(ax, gt_boxes, "lime")
    if not hasattr(result, "regions"):
        ax.set_title("no change regions on this result")
        return ax
    regs = sorted(display.result_regions(result), key=lambda g: -g["score"])
    if top is not None:
        regs = regs[:top]
    _boxes(ax, [g["box"] for g in regs], "magenta", lw=2.0,
           labels=[f"{k + 1}: {g['score']:.3g}" for k, g in enumerate(regs)])
    ax.set_title(f"{len(regs)} change regions" + (" (green: ground truth)" if len(gt_boxes) else ""))
    return ax


FIG_G_KEYS = ("iair_vs_r", "iair_vs_bits", "prior_effect_vs_keyframe_step")


def fig_g(report):
    """The paper's Fig. G from an EvaluationReport (or its dict, or the path of a
    `changedet evaluate --json` file): (a) IAIR vs R, (b) IAIR vs B with and without the motion
    prior, (c) the motion prior's effect vs the keyframe step, one panel per sweep the report
    has. IAIR: smaller is better. Returns the Figure (its axes: fig.axes)."""
    if isinstance(report, (str, bytes)) or hasattr(report, "__fspath__"):
        with open(report) as f:
            report = json.load(f)
    keys = [k for k in FIG_G_KEYS if report.get(k)]
    if not keys:
        raise ValueError("fig_g: the report has none of " + ", ".join(FIG_G_KEYS) +
                         " (evaluate with EvaluationOptions.sweep_r / sweep_bits / sweep_keyframe_step)")
    plt = _plt()
    fig, axes = plt.subplots(1, len(keys), figsize=(4.0 * len(keys), 3.6), squeeze=False)
    for ax, key in zip(axes[0], keys):
        rows = report[key]
        if key == "iair_vs_r":
            ax.plot([p["R"] for p in rows], [p["iair"] for p in rows], "o-")
            ax.set_xlabel("R (reference images)")
            ax.set_ylabel("IAIR (smaller is better)")
            ax.set_title("(a) IAIR vs R")
        elif key == "iair_vs_bits":
            bits = [p["B"] for p in rows]
            ax.plot(bits, [p["iair"] for p in rows], "o-", label="with motion prior")
            ax.plot(bits, [p["iair_without_motion_prior"] for p in rows], "s--", label="without")
            ax.set_xscale("log", base=2)
            ax.set_xticks(bits, [str(b) for b in bits])
            ax.set_xlabel("B (bits per binary code)")
            ax.set_ylabel("IAIR")
            ax.set_title("(b) IAIR vs B")
            ax.legend(fontsize=8)
        else:
            steps = [p["step"] for p in rows]
            pos = np.arange(len(steps))
            bottom = np.zeros(len(steps))
            for k, colour in (("better", "tab:green"), ("equal", "tab:gray"), ("worse", "tab:red")):
                counts = np.array([p.get(k, 0) for p in rows], dtype=float)
                ax.bar(pos, counts, bottom=bottom, color=colour, label=f"prior {k}")
                bottom += counts
            ax.set_xticks(pos, [str(x) for x in steps])
            ax.set_xlabel("keyframe step (frames)")
            ax.set_ylabel("tasks")
            ax.set_title("(c) motion prior effect vs keyframe step")
            ax.legend(fontsize=8)
    fig.suptitle(f"{report.get('tasks', '?')} tasks, {report.get('boxes', '?')} change boxes", fontsize=9)
    fig.tight_layout()
    return fig


def _mark_keyframes(ax, detector):
    kf = detector.keyframes()
    ax.plot(kf, np.zeros(len(kf)), "|", color="gray", label="keyframes")


def localization(result, detector=None, ax=None):
    """NBNN distance of the retrieved map frames against their frame index (the query's
    top-R along the map, best in orange). With `detector`, its keyframes are marked on the
    axis. Returns the Axes."""
    ax = _axes(ax)
    loc = result.localization
    if loc:
        frames, dist = zip(*loc)
        ax.scatter(frames, dist, s=18, label="retrieved (top-R)")
        ax.scatter([frames[0]], [dist[0]], s=60, color="tab:orange", label=f"best: frame {frames[0]}")
    if detector is not None:
        ax.set_xlim(-1, len(detector))
        _mark_keyframes(ax, detector)
    ax.set_xlabel("map frame")
    ax.set_ylabel("NBNN distance (smaller: closer)")
    ax.legend(fontsize=8)
    return ax


def stream(frames, detector=None, ax=None, truth=None, cmap="viridis"):
    """The camera stream's localization over time: for every StreamFrame (from
    ``ChangeDetector.stream`` or ``DetectionStream.push``) its posterior's top map frames as
    dots coloured by weight, the best frame as a line, each frame's own single-frame top-1 as
    grey crosses, and lost frames shaded. `truth` (optional): the true map frame per stream
    frame. With `detector`, the y axis spans the map. Returns the Axes."""
    plt = _plt()
    frames = list(frames)
    ax = _axes(ax)
    xs, ys, ws = [], [], []
    for f in frames:
        for fw in f.localization:
            xs.append(f.index)
            ys.append(fw.frame)
            ws.append(fw.weight)
    if xs:
        order = np.argsort(ws)  # heaviest drawn last (on top)
        sc = ax.scatter(np.asarray(xs)[order], np.asarray(ys)[order], c=np.asarray(ws)[order], s=14, cmap=cmap,
                        vmin=0, vmax=max(max(ws), 1e-9), label="posterior (top frames)")
        plt.colorbar(sc, ax=ax, fraction=0.046, pad=0.02, label="posterior weight")
    ax.plot([f.index for f in frames], [f.best_frame for f in frames], "-", color="tab:orange", lw=1.2, label="best")
    obs = [(f.index, f.observation[0].frame) for f in frames if len(f.observation)]
    if obs:
        ox, oy = zip(*obs)
        ax.scatter(ox, oy, marker="x", s=12, color="gray", label="single frame top-1")
    for f in frames:
        if f.lost:
            ax.axvspan(f.index - 0.5, f.index + 0.5, color="tab:red", alpha=0.12, lw=0)
    if truth is not None:
        ax.plot([f.index for f in frames], list(truth), "--", color="black", lw=1, label="truth")
    if detector is not None:
        ax.set_ylim(-1, len(detector))
    ax.set_xlabel("stream frame")
    ax.set_ylabel("map frame")
    ax.legend(fontsize=8, loc="best")
    return ax


def posterior(source, detector=None, ax=None):
    """The belief over the map's frames now: `source` is a DetectionStream (its filter) or a
    MapPositionFilter. The x axis is the map frame (with `detector`, its keyframes are marked).
    Returns the Axes."""
    filt = getattr(source, "filter", source)
    belief = np.asarray(filt.posterior, dtype=float)  # uniform before the first frame
    ax = _axes(ax)
    ax.fill_between(np.arange(belief.size), belief, step="mid", alpha=0.4)
    ax.plot(np.arange(belief.size), belief, drawstyle="steps-mid", lw=1)
    best = int(np.argmax(belief))
    ax.axvline(best, color="tab:orange", lw=1, label=f"best: frame {best}")
    if detector is not None:
        _mark_keyframes(ax, detector)
    ax.set_xlabel("map frame")
    ax.set_ylabel("posterior probability")
    ax.legend(fontsize=8)
    return ax
