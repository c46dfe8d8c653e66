"""The index page's aggregates: the paper's tables, the gain-versus-threshold plot and the gate's confusion view.

The tables are the benchmark report's own (evaluation/tables.py, same bootstrap resamples and seed as the run), turned
from Markdown into HTML; the gate's confusion view compares the gate (p > p_th) with "needed correcting", the
design's label on the test scenes: the original trajectory's PDMS does not exceed the split's mean human PDMS.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass
from html import escape
from pathlib import Path

import numpy as np

from browser.run_data import RunData

_BOLD = re.compile(r"\*\*(.+?)\*\*")


def markdown_table_html(md: str, css_class: str = "paper") -> str:
    """A GitHub pipe table (as evaluation/tables.py writes it) as an HTML table; **x** becomes bold."""
    lines = [ln for ln in md.strip().splitlines() if ln.startswith("|")]
    if len(lines) < 2:
        raise ValueError(f"not a Markdown table: {md[:80]!r}")

    def cells(line: str) -> list[str]:
        parts = re.split(r"(?<!\\)\|", line.strip()[1:-1])
        return [_BOLD.sub(r"<b>\1</b>", escape(p.strip().replace("\\|", "|"))) for p in parts]

    head = "".join(f"<th>{c}</th>" for c in cells(lines[0]))
    body = "".join("<tr>" + "".join(f"<td>{c}</td>" for c in cells(ln)) + "</tr>" for ln in lines[2:])
    return f'<table class="{css_class}"><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>'


def planner_evals(data: RunData):
    """evaluation.tables.PlannerEval of every planner, with the run's bootstrap settings."""
    from evaluation.tables import PlannerEval

    n_boot, seed = int(data.scale.get("bootstrap", 2000)), int(data.scale.get("seed", 0))
    return [PlannerEval(p, data.evals[p], n_boot, seed) for p in data.planners]


def paper_tables(evals, data: RunData) -> list[tuple[str, str]]:
    """(title, HTML) of Table 1, Table 2, the gate ablation and the threshold / step sweeps."""
    from evaluation import tables

    ev_opts = data.scale.get("evaluation", {})
    thresholds, alphas = ev_opts.get("thresholds", ()), ev_opts.get("alphas", ())
    out = [("Table 1: PDMS (NAVSIM v1.1)", tables.main_table(evals, "pdms")),
           ("Table 2: EPDMS (NAVSIM v2)", tables.main_table(evals, "epdms")),
           ("Ablation: the confidence gate", tables.gate_table(evals))]
    if thresholds:
        out.append(("Ablation: gate threshold sweep (ΔPDMS)", tables.sweep_table(evals, "thr", thresholds, "p_th")))
    if alphas:
        out.append(("Ablation: step sweep (ΔPDMS)", tables.sweep_table(evals, "alpha", alphas, "α")))
    return [(t, markdown_table_html(md)) for t, md in out]


def gain_plot(evals, data: RunData, out: Path) -> Path | None:
    """The report's gain-versus-threshold (and step) figure, drawn again from the same intervals."""
    from evaluation import figures, tables

    ev_opts = data.scale.get("evaluation", {})
    thresholds, alphas = tuple(ev_opts.get("thresholds", ())), tuple(ev_opts.get("alphas", ()))
    if not thresholds or not alphas:
        return None
    return figures.sweep_plot(out, thresholds, tables.sweep_intervals(evals, "thr", thresholds), alphas,
                              tables.sweep_intervals(evals, "alpha", alphas), data.threshold, data.alpha)


@dataclass(frozen=True)
class Confusion:
    """Gate decisions against "needed correcting" for one planner's scored test scenes."""

    planner: str
    open_needed: int
    open_fine: int
    closed_needed: int
    closed_fine: int
    mean_delta: dict  # cell name -> mean ΔPDMS of DriveVer in that cell (NaN if empty)
    auroc: float  # of p for "needed correcting"

    @property
    def n(self) -> int:
        return self.open_needed + self.open_fine + self.closed_needed + self.closed_fine


def label_threshold(data: RunData) -> tuple[float, str]:
    """The "needed correcting" threshold: the test split's mean human PDMS (design.md, section 3); without the human
    planner's evaluation, the training label threshold of the verification dataset."""
    if "human" not in data.evals:
        import json

        path = data.root / "dataset" / "manifest.json"
        try:
            value = float(json.loads(path.read_text())["thresholds"]["human_pdms"]["value"])
        except (OSError, ValueError, KeyError, TypeError):
            raise FileNotFoundError(f"{data.root}: no human planner evaluated and no label threshold in {path}; run "
                                    "the `dataset` stage (drivever benchmark) or evaluate the human planner") from None
        return value, "no human planner here: the verification dataset's label threshold (navtrain mean human PDMS)"
    ev = data.evals["human"]
    col = ev["names"].index("original")
    v = ev["scores"]["pdms/score"][:, col]
    v = v[np.isfinite(v)]
    if not len(v):
        raise ValueError("no human trajectory of the test split could be scored")
    return float(v.mean()), f"mean human PDMS on {data.split} ({len(v)} scenes)"


def auroc(scores: np.ndarray, positive: np.ndarray) -> float:
    """Area under the ROC curve of `scores` for `positive`: the share of (positive, negative) pairs the scores
    order right, ties counting half (Mann-Whitney U / n_pos n_neg); NaN if a class is empty."""
    scores, positive = np.asarray(scores, np.float64), np.asarray(positive, bool)
    pos, neg = scores[positive], scores[~positive]
    if not len(pos) or not len(neg):
        return math.nan
    d = pos[:, None] - neg[None, :]  # (n_pos, n_neg): a few hundred squared at most
    return float(np.mean((d > 0) + 0.5 * (d == 0)))


def confusion(data: RunData, planner: str, label_thr: float) -> Confusion:
    ev = data.evals[planner]
    col = {n: i for i, n in enumerate(ev["names"])}
    before = ev["scores"]["pdms/score"][:, col["original"]]
    after = ev["scores"]["pdms/score"][:, col["drivever-fp32"]]
    ok = np.isfinite(before) & np.isfinite(after) & np.isfinite(ev["p_fp32"])
    p, gate = ev["p_fp32"][ok], ev["p_fp32"][ok] > data.threshold
    needed = before[ok] <= label_thr
    delta = (after - before)[ok]
    cells = {"open_needed": gate & needed, "open_fine": gate & ~needed, "closed_needed": ~gate & needed,
             "closed_fine": ~gate & ~needed}
    means = {k: float(delta[m].mean()) if m.any() else math.nan for k, m in cells.items()}
    return Confusion(planner, *(int(m.sum()) for m in cells.values()), means, auroc(p, needed))


def confusion_html(conf: list[Confusion], label_thr: float, label_src: str, threshold: float) -> str:
    """One 2x2 table per planner (counts, share, mean ΔPDMS of DriveVer) plus precision / recall / AUROC."""
    from evaluation.tables import PLANNER_LABEL

    def pct(a, b):
        return f"{100 * a / b:.1f}%" if b else "n/a"

    def d(x):
        return "—" if not math.isfinite(x) else f"{100 * x:+.2f}"

    parts = [f'<p class="note">Needed correcting: the original trajectory\'s PDMS &le; {100 * label_thr:.2f} '
             f'({escape(label_src)}; design.md &sect;3 label). Gate open: p &gt; {threshold:g}. Each cell: scenes, '
             'share of the planner\'s scenes, mean ΔPDMS of DriveVer in points; green: the gate decided right, '
             'red: wrong.</p><div class="confusions">']
    for c in conf:
        rows = []
        for gate, a, b in (("open", c.open_needed, c.open_fine), ("closed", c.closed_needed, c.closed_fine)):
            da, db = c.mean_delta[f"{gate}_needed"], c.mean_delta[f"{gate}_fine"]
            rows.append(f"<tr><th>gate {gate}</th><td class='{gate}-needed'>{a} ({pct(a, c.n)})<br>"
                        f"<small>Δ {d(da)}</small></td><td class='{gate}-fine'>{b} ({pct(b, c.n)})<br>"
                        f"<small>Δ {d(db)}</small></td></tr>")
        prec = pct(c.open_needed, c.open_needed + c.open_fine)
        rec = pct(c.open_needed, c.open_needed + c.closed_needed)
        au = "n/a" if not math.isfinite(c.auroc) else f"{c.auroc:.3f}"
        parts.append(f'<div class="confusion"><h4>{escape(PLANNER_LABEL.get(c.planner, c.planner))} '
                     f'<small>({c.n} scenes)</small></h4><table class="confusion-table"><thead><tr><th></th>'
                     f'<th>needed correcting</th><th>did not</th></tr></thead><tbody>{"".join(rows)}</tbody></table>'
                     f'<p class="note">precision {prec}, recall {rec}, AUROC of p {au}</p></div>')
    parts.append("</div>")
    return "".join(parts)


def confidence_plot(data: RunData, label_thr: float, out: Path) -> Path:
    """Histograms of p per planner, split by "needed correcting", with the gate threshold."""
    from scenes.plotting import pyplot, save_figure
    from evaluation.tables import PLANNER_LABEL

    plt = pyplot()
    n = len(data.planners)
    fig, axes = plt.subplots(1, n, figsize=(2.6 * n + 0.6, 2.6), sharey=False, squeeze=False)
    bins = np.linspace(0, 1, 21)
    for ax, p in zip(axes[0], data.planners):
        ev = data.evals[p]
        col = ev["names"].index("original")
        before = ev["scores"]["pdms/score"][:, col]
        ok = np.isfinite(before) & np.isfinite(ev["p_fp32"])
        conf, needed = ev["p_fp32"][ok], before[ok] <= label_thr
        ax.hist([conf[needed], conf[~needed]], bins=bins, stacked=True, color=["#d62728", "#7f9fbf"],
                label=["needed correcting", "did not"])
        ax.axvline(data.threshold, color="k", ls="--", lw=0.8)
        ax.set_title(PLANNER_LABEL.get(p, p), fontsize=9)
        ax.set_xlabel("confidence p", fontsize=8)
        ax.tick_params(labelsize=7)
    axes[0][0].set_ylabel("scenes", fontsize=8)
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    return save_figure(fig, out)
