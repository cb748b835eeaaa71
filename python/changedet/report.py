"""EvaluationReport: what changedet.evaluate returns.

It is the `changedet evaluate --json` object (a dict: ``rep["iair"]``, ``rep["per_task"]``, ...)
that also prints as a one-line summary, shows as a table in a notebook and gives pandas
tables. EvaluationReport.read(path) loads a JSON file the command line wrote.
"""
import html
import json
import math

#: Columns of EvaluationReport.to_dataframe(), in order (one row per task).
TASK_COLUMNS = ("query", "query_frame", "iair", "iair_paper", "iair_without_motion_prior", "regions",
                "top1_correct", "top1_error_m", "features")

#: Columns of EvaluationReport.scorers_dataframe() first, in order (the rest of each row's keys follow).
SCORER_COLUMNS = ("name", "iair", "iair_ideal", "iair_over_ideal", "median_box_rank", "auc", "ap30", "ap50",
                  "best_f1", "ms")

#: Headline keys of the report, in display order.
SUMMARY_KEYS = ("tasks", "boxes", "scorer", "iair", "iair_ideal", "median_box_rank", "auc", "ap30", "ap50",
                "iair_paper", "iair_without_motion_prior", "motion_prior_better_share")


def _num(v, digits=3):
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return str(v)
    if isinstance(v, float) and not math.isfinite(v):
        return str(v)
    return f"{v:.{digits}g}" if isinstance(v, float) else str(v)


class EvaluationReport(dict):
    """The paper's protocol on a dataset with tasks: a dict of the `changedet evaluate` JSON
    keys (tasks, boxes, scorer and its iair, iair_ideal, median_box_rank, auc, ap30, ap50;
    iair_paper and iair_without_motion_prior of the paper scorer, motion_prior_better_share,
    the scorers table, localization, ms_per_query, per_task, and the sweeps iair_vs_r /
    iair_vs_bits / prior_effect_vs_keyframe_step when asked for)."""

    @classmethod
    def read(cls, path):
        """A report from a JSON file written by `changedet evaluate --json`."""
        with open(path) as f:
            return cls(json.load(f))

    def write(self, path):
        """Writes the report as JSON (the same keys the command line writes)."""
        with open(path, "w") as f:
            json.dump(self, f, indent=1)

    # ---- summaries --------------------------------------------------------------------------

    def summary_rows(self):
        """(name, value) pairs of the headline figures, in display order."""
        rows = []
        for key in SUMMARY_KEYS:
            if key in self:
                rows.append((key, self[key]))
        loc = self.get("localization", {})
        for key in ("top1", "top2", "top5", "top10", "median_top1_error_m"):
            if key in loc:
                rows.append((f"localization {key}", loc[key]))
        for key, v in self.get("ms_per_query", {}).items():
            rows.append((f"ms per query: {key}", v))
        return rows

    def __repr__(self):
        parts = [f"{k}={_num(v)}" for k, v in self.summary_rows()
                 if k in ("tasks", "boxes", "scorer", "iair", "iair_paper", "iair_without_motion_prior",
                          "localization top1", "localization top10")]
        sweeps = [k for k in ("iair_vs_r", "iair_vs_bits", "prior_effect_vs_keyframe_step") if self.get(k)]
        if sweeps:
            parts.append("sweeps: " + ", ".join(sweeps))
        return f"EvaluationReport({', '.join(parts)})"

    def _repr_html_(self):
        cell = "style='text-align:left;padding:1px 8px'"
        out = ["<div><b>EvaluationReport</b> (IAIR: smaller is better)<table style='border-collapse:collapse'>"]
        for k, v in self.summary_rows():
            out.append(f"<tr><td {cell}>{html.escape(k)}</td><td {cell}>{html.escape(_num(v, 4))}</td></tr>")
        out.append("</table>")
        for key, cols in (("iair_vs_r", ("R", "iair")),
                          ("iair_vs_bits", ("B", "iair", "iair_without_motion_prior")),
                          ("prior_effect_vs_keyframe_step", ("step", "better", "worse", "equal", "better_share")),
                          ("scorers", SCORER_COLUMNS)):
            rows = self.get(key) or []
            if not rows:
                continue
            out.append(f"<details><summary>{key}</summary><table style='border-collapse:collapse'><tr>")
            out.append("".join(f"<th {cell}>{c}</th>" for c in cols) + "</tr>")
            for r in rows:
                out.append("<tr>" + "".join(f"<td {cell}>{html.escape(_num(r.get(c, ''), 4))}</td>" for c in cols)
                           + "</tr>")
            out.append("</table></details>")
        out.append("</div>")
        return "".join(out)

    # ---- DataFrames ---------------------------------------------------------------------------

    def to_dataframe(self):
        """One row per task: query, query_frame, iair (the report's scorer), iair_paper,
        iair_without_motion_prior (the paper scorer with and without the motion prior), regions,
        top1_correct, top1_error_m, features (needs pandas: Debian's python3-pandas)."""
        from .display import require_pandas

        pd = require_pandas("EvaluationReport.to_dataframe()")
        rows = [{c: t.get(c) for c in TASK_COLUMNS} for t in self.get("per_task", [])]
        return pd.DataFrame(rows, columns=list(TASK_COLUMNS))

    def sweep_dataframe(self, key):
        """One of the sweeps (iair_vs_r, iair_vs_bits, prior_effect_vs_keyframe_step) or the
        scorers table as a DataFrame."""
        from .display import require_pandas

        pd = require_pandas(f"EvaluationReport.sweep_dataframe({key!r})")
        if key not in self:
            raise KeyError(f"{key!r}: not in this report (evaluate with the matching EvaluationOptions sweep); "
                           f"it has {sorted(self)}")
        return pd.DataFrame(self[key])

    def scorers_dataframe(self):
        """The `scorers` table (the report's scorer first, then EvaluationOptions.scorers /
        evaluate --scorers) as a DataFrame: name, iair, iair_ideal, iair_over_ideal,
        median_box_rank, auc, ap30, ap50, best_f1, ms, then the other keys of each row
        (available, note, best_f1_threshold, regions)."""
        df = self.sweep_dataframe("scorers")
        for c in SCORER_COLUMNS:
            if c not in df.columns:
                df[c] = None
        return df[list(SCORER_COLUMNS) + [c for c in df.columns if c not in SCORER_COLUMNS]]
