"""The number tables of ``docs/RESULTS.md``, generated from the data the commands wrote.

Each table sits in RESULTS.md between ``<!-- generated:NAME -->`` and ``<!-- /generated -->``;
:func:`render` makes it from the full figure runs of both controller variants
(``figures/summary_full.json``, ``figures/text/summary_full.json``), the sensitivity study
(``figures/sensitivity.json``) and the radio study (``figures/radio.json``); :func:`update`
rewrites the blocks in place, and ``tests/baselines/test_results_md.py`` fails when the file
and the data disagree. Rerun after any of those commands::

    python -m kilo_env.baselines.experiments.results_md docs
"""

from __future__ import annotations

import csv
import json
import math
import re
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from kilo_env.atomic import atomic_write

BLOCK = re.compile(r"(<!-- generated:(\w+) -->\n)(.*?)(<!-- /generated -->)", re.S)

PAPER = {
    "fig3": {"giant_180s": "nearly all (a few pairs drift off)", "diffusion_giant_180s": "~20"},
    "fig5": {"coordinate_mean_m": "~0.25 (the mean contour: 0.345)", "consensus": "~400 s"},
}
"""What the paper reports, where it gives a number or a clear statement (Sec. IV)."""

Summary = dict[str, Any]
DATA = {"firmware": "figures/summary_full.json", "text": "figures/text/summary_full.json",
        "sensitivity": "figures/sensitivity.json", "radio": "figures/radio.json",
        "suite_paper": "figures/scripted/suite_paper.json",
        "suite_train": "figures/scripted/suite_train.json",
        "suite_test": "figures/scripted/suite_test.json",
        "firmware_fig5_csv": "figures/fig5_radial_timeseries.csv",
        "text_fig5_csv": "figures/text/fig5_radial_timeseries.csv",
        "protocol_test": "protocol/recipe/protocol_test.json",
        "protocol_train": "protocol/recipe/protocol_train.json",
        "protocol_paper": "protocol/recipe/protocol_paper.json"}
"""Where the data live, relative to ``docs/``."""
VARIANT_NAMES = ("firmware", "text")


def _f(x: float, digits: int = 3) -> str:
    return f"{x:.{digits}g}" if abs(x) < 1 else f"{x:.{max(digits, 3)}g}"


def _fig3(s: dict[str, Summary]) -> str:
    rows = [("N = 40, end of dispersion", "paper", *s)]
    get: list[tuple[str, str, Callable[[dict], str]]] = [
        ("covered area [m²]", "rises, saturates", lambda k: _f(k["N40"]["coverage_end_m2"])),
        ("mean degree at the end", "falls, saturates",
         lambda k: _f(k["N40"]["mean_degree_end"])),
        ("giant component at 180 s", PAPER["fig3"]["giant_180s"],
         lambda k: _f(k["N40"]["giant_180s_mean"])),
        ("giant component at the end", "", lambda k: _f(k["N40"]["giant_end_mean"])),
        ("components at the end", "", lambda k: _f(k["N40"]["n_components_end_mean"])),
        ("diffusion: giant component at 180 s", PAPER["fig3"]["diffusion_giant_180s"],
         lambda k: _f(k["diffusion"]["giant_180s_mean"])),
    ]
    for label, paper, fn in get:
        rows.append((label, paper, *(fn(v["key_numbers"]["fig3"]) for v in s.values())))
    return _table(rows)


def _errors(fig: str, s: dict[str, Summary]) -> str:
    rows = [(f"{fig}: mean over runs", "paper", *s)]
    for key, label in (("spatial_trueness_error_norm", "E_T positions at 200 s / end"),
                       ("spatial_precision_error_norm", "E_P positions at 200 s / end"),
                       ("spatial_accuracy_error_norm", "E_A positions at 200 s / end"),
                       ("precision_error_norm", "E_P estimates at 400 s / end"),
                       ("coordinate_mean_m", "mean radius / distance to the diagonal [m] end")):
        cells = []
        for v in s.values():
            k = v["key_numbers"][fig][key]
            cells.append(_f(k["end"]) if key == "coordinate_mean_m" else
                         f"{_f(k['t400' if key == 'precision_error_norm' else 't200'])}"
                         f" / {_f(k['end'])}")
        paper = PAPER.get(fig, {}).get(key, "")
        rows.append((label, paper, *cells))
    if fig == "fig5":
        rows.append(("half the swarm in phototaxis at [s]", PAPER["fig5"]["consensus"],
                     *(_f(v["key_numbers"]["fig5"]["phase_times_s"]["phototaxis_half"])
                       for v in s.values())))
    return _table(rows)


CONSENSUS_KEYS = (("time_to_consensus_s", "time to consensus [s] (change of E_P < 1e-4)"),
                  ("precision_error_norm", "E_P of the estimates, whole swarm"),
                  ("giant_precision_error_norm", "E_P of the estimates inside the giant component"),
                  ("components_disagreeing", "components that disagree with the giant one"),
                  ("giant_component", "giant component"),
                  ("robots_isolated", "isolated robots (no one within r_comm)"))


def _consensus(d: dict[str, Any]) -> str:
    """Fig. 5's consensus metrics at the end of every run, from the timeseries CSVs."""
    rows = [("Fig. 5, end (mean over runs)", *VARIANT_NAMES)]
    ends = {v: _last_rows(d[f"{v}_fig5_csv"]) for v in VARIANT_NAMES}
    for key, label in CONSENSUS_KEYS:
        cells = []
        for v in VARIANT_NAMES:
            vals = [float(r[key]) for r in ends[v]]
            reached = [x for x in vals if math.isfinite(x)]
            cell = _f(sum(reached) / len(reached), 3) if reached else "not reached"
            if key == "time_to_consensus_s":
                cell += f" ({len(reached)} of {len(vals)} runs)"
            cells.append(cell)
        rows.append((label, *cells))
    return _table(rows)


def _last_rows(rows: list[dict[str, str]]) -> list[dict[str, str]]:
    """The last recorded row of every run."""
    last: dict[str, dict[str, str]] = {}
    for r in rows:
        last[r["run"]] = r
    return list(last.values())


def _fig6(s: dict[str, Summary]) -> str:
    rows = [("Fig. 6, end", "paper", *s)]
    first = next(iter(s.values()))["key_numbers"]["fig6"]
    for cond in first:
        for key, label in (("spatial_accuracy_error_norm_mean", "E_A positions"),
                           ("giant_component_mean", "giant component")):
            paper = ("lowest E_A, most robots kept" if cond == "collective" and
                     label == "E_A positions" else "")
            rows.append((f"{cond}: {label}", paper,
                         *(_f(v["key_numbers"]["fig6"][cond][key]) for v in s.values())))
    return _table(rows)


def _fig4(d: dict[str, Any]) -> str:
    k4 = d["firmware"]["key_numbers"]["fig4"]
    sizes = list(k4)
    rows = [("1000 graphs per point (Eq. 1; no controller, so no variant)", *sizes)]
    for label, fn in (
            ("steady E_P at the lowest / highest mean degree",
             lambda k: f"{_f(k['ep_steady'][0])} / {_f(k['ep_steady'][-1])}"),
            ("peak of t_ss [iterations] at mean degree",
             lambda k: f"{_f(k['peak_t_ss'])} at {_f(k['peak_mean_degree'])}"),
            ("t_ss at the lowest / highest degree",
             lambda k: f"{_f(k['t_ss_mean'][0])} / {_f(k['t_ss_mean'][-1])}"),
            ("fraction of connected graphs at the peak",
             lambda k: _f(k["frac_connected_at_peak"]))):
        rows.append((label, *(fn(k4[n]) for n in sizes)))
    return _table(rows)


def _walltime(d: dict[str, Any]) -> str:
    rows = [("full run, 2 cores", "firmware [s]", "text [s]")]
    fw, tx = (d[v]["wall_time_s"] for v in ("firmware", "text"))
    for key in fw:
        rows.append((key, _f(fw[key], 4), _f(tx.get(key, math.nan), 4)))
    return _table(rows)


def _sensitivity(d: dict[str, Any]) -> str:
    rows = [("condition (5 runs each)", "Fig. 3c giant (of 40)", "Fig. 5 mean radius [m]",
             "Fig. 5 E_T (positions)", "E_P (positions)", "outside the giant", "z_col")]
    for r in d["sensitivity"]["rows"]:
        rows.append((r["name"], *(f"{_f(r[c + '_mean'])} ± {_f(r[c + '_std'], 2)}" for c in (
            "fig3c_giant", "fig5_radius_m", "fig5_spatial_trueness", "fig5_spatial_precision",
            "fig5_outside_giant", "fig5_z_col"))))
    paper = d["sensitivity"]["paper"]
    rows.append(("paper", _f(paper["fig3c_giant"]), _f(paper["fig5_radius_m"]), "", "", "",
                 ""))
    return _table(rows)


def _radio(d: dict[str, Any]) -> str:
    rows = [("radio (16 runs each)", "heard / s (start patch)", "Fig. 3 giant at 180 s",
             "Fig. 3 giant at 300 s", "Fig. 3 mean degree at 300 s", "Fig. 5 E_A (positions)",
             "Fig. 5 E_P (positions)", "Fig. 5 mean radius [m]")]
    for r in d["radio"]["rows"]:
        rows.append((r["name"], _f(r["heard_per_s_mean"]),
                     *(f"{_f(r[c + '_mean'])} ± {_f(r[c + '_std'], 2)}" for c in (
                         "fig3_giant_180s", "fig3_giant_end", "fig3_mean_degree_end",
                         "fig5_spatial_accuracy", "fig5_spatial_precision", "fig5_radius_m"))))
    return _table(rows)


def _scripted(d: dict[str, Any]) -> str:
    """The scripted controllers on the three suites: mean final spatial E_A and giant."""
    suites = ("paper", "train", "test")
    policies = list(d["suite_test"]["policies"])
    rows = [("suite", "metric", *policies)]
    for suite in suites:
        pol = d[f"suite_{suite}"]["policies"]
        for key, label in (("spatial_accuracy_error_norm", "E_A spatial"),
                           ("giant_component", "giant")):
            rows.append((suite, label, *(_f(pol[p]["mean"][key]) for p in policies)))
    return _table(rows)


def _interval(point: float | None, ci: list[float] | None) -> str:
    if point is None:
        return "(reference)"
    return f"{point:.3f} [{ci[0]:.3f}, {ci[1]:.3f}]"


def _protocol(d: dict[str, Any]) -> str:
    """The learned and scripted policies with the protocol's statistics on every suite
    (``kilo-env protocol evaluate``'s JSON): mean, IQM and PoI with their 95 % intervals."""
    rows = [("suite", "policy", "runs", "n / field", "mean", "IQM", "PoI vs reference")]
    for suite in ("test", "train", "paper"):
        res = d[f"protocol_{suite}"]
        for label, st in res["stats"].items():
            rows.append((suite, label + (" (ref.)" if label == res["reference"] else ""),
                         str(st["runs"]), str(st["samples_per_field"]),
                         _interval(st["mean"], st["mean_ci"]),
                         _interval(st["iqm"], st["iqm_ci"]), _interval(st["poi"], st["poi_ci"])))
    return _table(rows)


def _table(rows: list[tuple[str, ...]]) -> str:
    head, *body = rows
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(r) + " |" for r in body]
    return "\n".join(lines) + "\n"


def _variants(fn: Callable[[dict[str, Summary]], str]) -> Callable[[dict[str, Any]], str]:
    return lambda d: fn({v: d[v] for v in ("firmware", "text")})


RENDERERS: dict[str, Callable[[dict[str, Any]], str]] = {
    "walltime": _walltime,
    "fig3": _variants(_fig3),
    "fig4": _fig4,
    "fig5": _variants(lambda s: _errors("fig5", s)),
    "fig5_consensus": _consensus,
    "fig6": _variants(_fig6),
    "fig7": _variants(lambda s: _errors("fig7", s)),
    "sensitivity": _sensitivity,
    "scripted": _scripted,
    "radio": _radio,
    "protocol": _protocol,
}
"""One table per block name."""


def load(docs: str | Path) -> dict[str, Any]:
    """Every data file of :data:`DATA` under ``docs``; the two figure summaries are checked
    to be the full runs of their variants."""
    out = {}
    for name, rel in DATA.items():
        path = Path(docs) / rel
        if path.suffix == ".csv":
            with path.open(newline="") as fh:
                out[name] = list(csv.DictReader(fh))
            continue
        data = json.loads(path.read_text())
        if name in ("firmware", "text") and (data.get("variant") != name
                                             or data.get("preset") != "full"):
            raise ValueError(f"{path} is not the full run of the {name} variant "
                             f"(preset {data.get('preset')!r}, variant {data.get('variant')!r})")
        out[name] = data
    return out


def render(data: dict[str, Any]) -> dict[str, str]:
    """Every block's table from :func:`load`'s data."""
    return {name: fn(data) for name, fn in RENDERERS.items()}


def update(text: str, data: dict[str, Any]) -> str:
    """``text`` with every generated block replaced by its table."""
    tables = render(data)
    return BLOCK.sub(lambda m: m.group(1) + tables[m.group(2)] + m.group(4), text)


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1:
        print("usage: python -m kilo_env.baselines.experiments.results_md DOCS_DIR",
              file=sys.stderr)
        return 2
    docs = Path(args[0])
    path = docs / "RESULTS.md"
    data = load(docs)
    # an update in place of a hand-written file's generated blocks, the rest kept: unguarded
    with atomic_write(path, "w", guard=False) as fh:
        fh.write(update(path.read_text(), data))
    print(f"updated {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
