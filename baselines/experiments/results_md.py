"""The key-number tables of ``docs/RESULTS.md``, generated from the figures' ``summary.json``.

Each table sits in RESULTS.md between ``<!-- generated:NAME -->`` and ``<!-- /generated -->``;
:func:`render` makes it from the full runs of both controller variants, :func:`update`
rewrites the blocks in place, and ``tests/baselines/test_results_md.py`` fails when the file
and the summaries disagree. Rerun after ``kilo-env figures``::

    python -m kilo_env.baselines.experiments.results_md docs/RESULTS.md \\
        docs/figures/summary_full.json docs/figures/text/summary_full.json
"""

from __future__ import annotations

import json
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


def _table(rows: list[tuple[str, ...]]) -> str:
    head, *body = rows
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(r) + " |" for r in body]
    return "\n".join(lines) + "\n"


RENDERERS: dict[str, Callable[[dict[str, Summary]], str]] = {
    "fig3": _fig3,
    "fig5": lambda s: _errors("fig5", s),
    "fig6": _fig6,
    "fig7": lambda s: _errors("fig7", s),
}
"""One table per block name."""


def load(paths: dict[str, str | Path]) -> dict[str, Summary]:
    """``{variant: summary}`` from ``{variant: path}`` (checked: a full run of that variant)."""
    out = {}
    for variant, path in paths.items():
        data = json.loads(Path(path).read_text())
        if data.get("variant", "firmware") != variant or data.get("preset") != "full":
            raise ValueError(f"{path} is not the full run of the {variant} variant "
                             f"(preset {data.get('preset')!r}, variant {data.get('variant')!r})")
        out[variant] = data
    return out


def render(summaries: dict[str, Summary]) -> dict[str, str]:
    """Every block's table."""
    return {name: fn(summaries) for name, fn in RENDERERS.items()}


def update(text: str, summaries: dict[str, Summary]) -> str:
    """``text`` with every generated block replaced by its table."""
    tables = render(summaries)
    return BLOCK.sub(lambda m: m.group(1) + tables[m.group(2)] + m.group(4), text)


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 3:
        print("usage: python -m kilo_env.baselines.experiments.results_md RESULTS.md "
              "FIRMWARE_SUMMARY TEXT_SUMMARY", file=sys.stderr)
        return 2
    path = Path(args[0])
    summaries = load({"firmware": args[1], "text": args[2]})
    with atomic_write(path, "w") as fh:
        fh.write(update(path.read_text(), summaries))
    print(f"updated {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
