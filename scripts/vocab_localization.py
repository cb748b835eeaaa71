#!/usr/bin/env python3
"""Localization top-1 / top-10 of BoLCF alone with each vocabulary on one dataset, the way
`changedet evaluate` counts it (a retrieved frame is correct within --radius m of the query's
pose, else of the pose of query_frame; without poses within exclusion + 1 frames), without
building the rest of a map: each vocabulary indexes the dataset's frames once, then every
task's query is localized with its exclusion window.

    PYTHONPATH=build/python /usr/bin/python3 scripts/vocab_localization.py DATASET \\
        map uint8=default.vocab float32=default_f32.vocab

`map` = a vocabulary trained on the dataset's own frames (what map build does without
--vocabulary). Prints one line per vocabulary: top1 top10 words seconds."""
import json
import os
import sys
import time

import cv2
import numpy as np

import changedet as cd


def main(argv):
    if len(argv) < 3:
        print(__doc__, file=sys.stderr)
        return 2
    data, specs = argv[1], argv[2:]
    radius = 10.0
    seq = cd.Sequence.open(data)
    tasks = json.load(open(os.path.join(data, "tasks.json")))
    exclusion = tasks.get("exclusion", 400)
    centers = [seq.frame(i).pose.center() if seq.frame(i).pose is not None else None for i in range(len(seq))]
    for spec in specs:
        label, _, path = spec.partition("=")
        t0 = time.time()
        vocab = cd.Vocabulary.open_file(path) if path else None
        loc, st = cd.BolcfLocalizer.build(seq, cd.BolcfOptions(), vocab)
        top1 = top10 = 0
        for t in tasks["tasks"]:
            img = cv2.imread(os.path.join(data, t["query"]), cv2.IMREAD_COLOR)
            if img is None:
                raise RuntimeError(f"{data}: cannot read query {t['query']}")
            qf = t["query_frame"]
            res = loc.localize(img, top_r=10, exclude_frame=qf if exclusion > 0 else -1, exclusion=exclusion)
            if "query_pose" in t:
                p = np.array(t["query_pose"], dtype=float).reshape(3, 4)
                qc = p[:, 3]
            else:
                qc = centers[qf]

            def correct(f):
                if qc is not None and centers[f] is not None:
                    return float(np.linalg.norm(np.asarray(centers[f]) - np.asarray(qc))) <= radius
                return abs(f - qf) <= exclusion + 1

            ok = [correct(r.frame) for r in res]
            top1 += bool(ok[:1] and ok[0])
            top10 += any(ok[:10])
        n = len(tasks["tasks"])
        print(f"{os.path.basename(os.path.normpath(data)):<14} {label:<12} {top1 / n:6.3f} {top10 / n:6.3f} "
              f"{st.words:8d} {time.time() - t0:7.1f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
