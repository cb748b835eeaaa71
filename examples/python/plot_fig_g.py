"""The paper's Fig. G (a)-(c) from a `changedet evaluate` JSON written with the sweeps:

    changedet evaluate --dataset DIR --json ev.json --sweep-r 1,2,3,5,10 \\
        --sweep-bits 16,32,64,128,256 --sweep-keyframe-step 1,2,5,10,20
    /usr/bin/python3 examples/python/plot_fig_g.py ev.json fig_g.png

(a) IAIR vs R, (b) IAIR vs B with and without the motion prior, (c) the share of tasks in
which the motion prior gives the better IAIR, vs the keyframe step. IAIR: smaller is better.
"""
import argparse
import json

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("json", help="changedet evaluate --json output with iair_vs_r / iair_vs_bits / "
                                 "prior_effect_vs_keyframe_step")
    ap.add_argument("png", help="figure to write")
    args = ap.parse_args()
    with open(args.json) as f:
        ev = json.load(f)
    for key in ("iair_vs_r", "iair_vs_bits", "prior_effect_vs_keyframe_step"):
        if not ev.get(key):
            raise SystemExit(f"{args.json}: no '{key}' rows (run changedet evaluate with the sweep flags)")

    fig, ax = plt.subplots(1, 3, figsize=(12, 3.6))
    r = ev["iair_vs_r"]
    ax[0].plot([p["R"] for p in r], [p["iair"] for p in r], "o-")
    ax[0].set_xlabel("R (reference images)")
    ax[0].set_ylabel("IAIR (smaller is better)")
    ax[0].set_title("(a) IAIR vs R")

    b = ev["iair_vs_bits"]
    bits = [p["B"] for p in b]
    ax[1].plot(bits, [p["iair"] for p in b], "o-", label="with motion prior")
    ax[1].plot(bits, [p["iair_without_motion_prior"] for p in b], "s--", label="without")
    ax[1].set_xscale("log", base=2)
    ax[1].set_xticks(bits, [str(x) for x in bits])
    ax[1].set_xlabel("B (bits per binary code)")
    ax[1].set_ylabel("IAIR")
    ax[1].set_title("(b) IAIR vs B")
    ax[1].legend(fontsize=8)

    s = ev["prior_effect_vs_keyframe_step"]
    steps = [p["step"] for p in s]
    pos = list(range(len(steps)))
    ax[2].bar(pos, [p["better_share"] for p in s], color="tab:green", label="prior better")
    ax[2].bar(pos, [p["worse"] / max(1, p["better"] + p["worse"] + p["equal"]) for p in s],
              bottom=[p["better_share"] for p in s], color="tab:red", label="prior worse")
    ax[2].axhline(0.5, color="gray", lw=0.8, ls=":")
    ax[2].set_xticks(pos, [f"{x}\n(1/{x})" for x in steps])
    ax[2].set_xlabel("keyframe step (sampling ratio)")
    ax[2].set_ylabel("share of tasks")
    ax[2].set_ylim(0, 1.3)
    ax[2].set_title("(c) motion prior effect vs keyframe step")
    ax[2].legend(fontsize=8, loc="upper center", ncol=2)
    fig.suptitle(f"{ev.get('tasks', '?')} tasks, {ev.get('boxes', '?')} change boxes", fontsize=9)
    fig.tight_layout()
    fig.savefig(args.png, dpi=110)
    print(f"wrote {args.png}")


if __name__ == "__main__":
    main()
