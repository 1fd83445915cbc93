"""The evaluation protocol: K training seeds, >= 5 episodes per field, intervals, not a number.

Two halves (``kilo-env protocol train`` / ``kilo-env protocol evaluate``, docs/TRAINING.md):

- :func:`train_seeds` trains one config on K seeds one after another into ``OUT/seed<S>``;
  a rerun skips finished seeds and resumes a partial one (:func:`kilo_env.training.train.train`
  with ``resume``).
- :func:`evaluate_protocol` plays every policy on a suite's fixed episodes
  (:func:`kilo_env.baselines.experiments.suites.run_suites`) and reports, per policy, the mean
  and the interquartile mean (IQM) of the final spatial E_A / Var_ROI over (training seed x
  field x episode), each with a 95 % stratified-bootstrap interval (strata = fields), and the
  probability of improvement (PoI) over a reference policy (the paper's controller), with its
  interval -- the protocol of Agarwal et al., "Deep RL at the Edge of the Statistical
  Precipice" (NeurIPS 2021).

The statistics (:func:`aggregate_mean`, :func:`aggregate_iqm`,
:func:`probability_of_improvement`, :func:`stratified_bootstrap_ci`, :func:`poi_ci`) are
written here with numpy rather than taken from ``rliable``: ``rliable.library`` 1.2.0 (the
stratified bootstrap) does not import with this project's pandas 3 (its ``arch`` 7.2 calls a
pandas ``deprecate_kwarg`` that changed signature), pulls in ``arch``, ``statsmodels``,
``seaborn``, ``patsy``, ``formulaic`` and ``narwhals``, and its ``StratifiedBootstrap`` draws
its indices from numpy's global generator (``np.random.choice``), ignoring its
``random_state``. Here every draw comes from a seeded ``numpy.random.Generator`` and the
replicates are vectorised. The definitions are rliable's (``rliable.metrics``: mean of the
per-task means, ``scipy.stats.trim_mean(scores, 0.25)`` over all runs and tasks, the
Mann-Whitney probability averaged over tasks; its interval: runs resampled independently per
method within every task, percentile intervals); tests/training/test_protocol_stats.py checks
them against a hand computation and, when rliable is installed, against ``rliable.metrics``.

Score arrays are ``(n, F)``: ``n`` samples per field = training seeds x episodes (a scripted
policy has one "seed"), ``F`` fields; lower is better (an error).

Seeds: evaluation episode ``k`` of field ``i`` is seeded from ``(--seed, suite name, suite
version, i)`` and ``k`` (:meth:`~kilo_env.baselines.experiments.suites.Suite.field_seed`);
the training seed never enters, so every training seed and every policy plays the very same
episodes, and no episode shares a seed derivation with training (training streams are
``SeedSequence([train seed, stage, step])``; suite seeds are SHA-256 hashes of the suite).
The bootstrap has its own generator, seeded by ``--seed`` on a separate stream.
"""

from __future__ import annotations

import json
import os
import re
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from kilo_env.atomic import atomic_path, atomic_unit, atomic_write

__all__ = [
    "MIN_EPISODES",
    "PROTOCOL_METRIC",
    "PolicyRuns",
    "ProtocolResult",
    "aggregate_iqm",
    "aggregate_mean",
    "evaluate_protocol",
    "format_protocol_table",
    "parse_policy",
    "parse_seeds",
    "plot_protocol",
    "poi_ci",
    "ppo_runs",
    "probability_of_improvement",
    "seed_dirs",
    "stratified_bootstrap_ci",
    "train_seeds",
    "write_protocol_outputs",
]

PROTOCOL_METRIC = "spatial_accuracy_error_norm"
"""The score: final-step spatial E_A / Var_ROI(field) (lower is better)."""
MIN_EPISODES = 5
"""Fewest episodes per field the protocol accepts (issue 18)."""
BOOTSTRAP_STREAM = 0xB007
"""Seed stream of the bootstrap generator (``SeedSequence([seed, BOOTSTRAP_STREAM])``)."""
SEED_DIR = re.compile(r"seed(\d+)")


# ================================================================================ statistics
def _scores(scores: Any, what: str = "scores") -> np.ndarray:
    """``scores`` as a finite float ``(n, F)`` array with n >= 1, F >= 1."""
    a = np.asarray(scores, dtype=np.float64)
    if a.ndim != 2 or a.shape[0] < 1 or a.shape[1] < 1:
        raise ValueError(f"{what} must be a (samples, fields) array, got shape {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"{what} hold NaN or inf")
    return a


def aggregate_mean(scores: np.ndarray) -> float:
    """Mean over fields of the per-field means (``scores`` ``(n, F)``)."""
    return float(np.mean(_scores(scores).mean(axis=0)))


def _iqm_rows(flat: np.ndarray) -> np.ndarray:
    """IQM of every row of ``flat`` ``(R, m)``: drop ``floor(m / 4)`` values at each end of
    the sorted row and average the rest (``scipy.stats.trim_mean(x, 0.25)``)."""
    m = flat.shape[1]
    cut = int(0.25 * m)
    return np.sort(flat, axis=1)[:, cut:m - cut].mean(axis=1)


def aggregate_iqm(scores: np.ndarray) -> float:
    """Interquartile mean over all samples of all fields: the middle 50 % of the pooled
    values (``floor(n F / 4)`` dropped at each end), averaged."""
    a = _scores(scores)
    return float(_iqm_rows(a.reshape(1, -1))[0])


def _poi_rows(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """PoI of ``x`` ``(R, nx, F)`` over ``y`` ``(R, ny, F)`` per replicate, lower better."""
    out = np.zeros(x.shape[0])
    for f in range(x.shape[2]):
        xi = x[:, :, f][:, :, None]
        yi = y[:, :, f][:, None, :]
        out += ((xi < yi).mean(axis=(1, 2)) + 0.5 * (xi == yi).mean(axis=(1, 2)))
    return out / x.shape[2]


def probability_of_improvement(x: np.ndarray, y: np.ndarray) -> float:
    """P(X improves on Y) averaged over fields, for errors (lower is better): on every
    field, the share of pairs (x sample, y sample) with ``x < y``, ties counting one half
    (the Mann-Whitney U statistic / (nx ny)); then the mean over fields. ``x`` ``(nx, F)``,
    ``y`` ``(ny, F)``; the sample counts may differ, the fields must match."""
    x, y = _scores(x, "x"), _scores(y, "y")
    if x.shape[1] != y.shape[1]:
        raise ValueError(f"x has {x.shape[1]} fields, y {y.shape[1]}")
    return float(_poi_rows(x[None], y[None])[0])


def _rng(seed: int | np.random.Generator) -> np.random.Generator:
    if isinstance(seed, np.random.Generator):
        return seed
    return np.random.default_rng(np.random.SeedSequence([int(seed), BOOTSTRAP_STREAM]))


def _resample(a: np.ndarray, rng: np.random.Generator, reps: int) -> np.ndarray:
    """``reps`` stratified resamples ``(reps, n, F)`` of ``a`` ``(n, F)``: within every field
    (stratum) its ``n`` samples drawn with replacement."""
    n, f = a.shape
    idx = rng.integers(0, n, size=(reps, n, f))
    return a[idx, np.arange(f)[None, None, :]]


def _percentile(values: np.ndarray, size: float) -> tuple[float, float]:
    alpha = (1.0 - size) / 2.0
    lo, hi = np.quantile(values, [alpha, 1.0 - alpha])
    return float(lo), float(hi)


def _check_ci(reps: int, size: float) -> None:
    if not isinstance(reps, int | np.integer) or isinstance(reps, bool) or reps < 100:
        raise ValueError(f"reps must be an integer >= 100, got {reps!r}")
    if not 0.0 < float(size) < 1.0:
        raise ValueError(f"the interval size must be in (0, 1), got {size!r}")


CHUNK = 2_000
"""Replicates drawn at once (memory: CHUNK x samples x fields floats)."""


def stratified_bootstrap_ci(scores: np.ndarray, statistic: str,
                            seed: int | np.random.Generator = 0, reps: int = 10_000,
                            size: float = 0.95) -> tuple[float, float]:
    """Percentile interval of ``statistic`` (``"mean"`` or ``"iqm"``) of ``scores``
    ``(n, F)`` from ``reps`` stratified bootstrap resamples (strata = fields: every field
    keeps its ``n`` samples, drawn with replacement from its own)."""
    a = _scores(scores)
    _check_ci(reps, size)
    if statistic not in ("mean", "iqm"):
        raise ValueError(f"statistic must be 'mean' or 'iqm', got {statistic!r}")
    rng = _rng(seed)
    values = []
    for start in range(0, reps, CHUNK):
        r = _resample(a, rng, min(CHUNK, reps - start))
        values.append(r.mean(axis=(1, 2)) if statistic == "mean"
                      else _iqm_rows(r.reshape(r.shape[0], -1)))
    return _percentile(np.concatenate(values), size)


def poi_ci(x: np.ndarray, y: np.ndarray, seed: int | np.random.Generator = 0,
           reps: int = 10_000, size: float = 0.95) -> tuple[float, float]:
    """Percentile interval of :func:`probability_of_improvement` of ``x`` over ``y``: both
    resampled independently, each stratified by field (rliable's
    ``StratifiedIndependentBootstrap``)."""
    x, y = _scores(x, "x"), _scores(y, "y")
    if x.shape[1] != y.shape[1]:
        raise ValueError(f"x has {x.shape[1]} fields, y {y.shape[1]}")
    _check_ci(reps, size)
    rng = _rng(seed)
    values = []
    for start in range(0, reps, CHUNK):
        k = min(CHUNK, reps - start)
        values.append(_poi_rows(_resample(x, rng, k), _resample(y, rng, k)))
    return _percentile(np.concatenate(values), size)


# ================================================================================ policies
@dataclass(frozen=True)
class PolicyRuns:
    """One policy of the protocol: a label and its runs, ``(run name, make_policy spec,
    keywords)``; a multi-seed PPO directory has one run per seed, a scripted policy one."""

    label: str
    runs: tuple[tuple[str, str, tuple[tuple[str, Any], ...]], ...]

    def specs(self):
        """The runs as suite :class:`~kilo_env.baselines.experiments.suites.PolicySpec`,
        labelled ``LABEL/RUN``."""
        from kilo_env.baselines.experiments.suites import PolicySpec

        return [PolicySpec(f"{self.label}/{run}", spec, dict(kw)) for run, spec, kw in self.runs]


def _kw_value(text: str) -> Any:
    try:
        return json.loads(text)
    except ValueError:
        return text


def parse_policy(text: str) -> PolicyRuns:
    """``NAME`` or ``NAME:KEY=VALUE,KEY=VALUE`` of a scripted policy (``paper``,
    ``paper:variant=text``, ``individual:t_sw=80``); labels ``paper``, ``paper(text)``,
    ``individual(t_sw=80)``. ValueError for an unknown name or a malformed keyword."""
    from kilo_env.baselines import POLICY_NAMES

    name, _, rest = str(text).partition(":")
    name = name.strip()
    if name not in POLICY_NAMES:
        raise ValueError(f"--policy {text!r}: unknown policy {name!r}; choose one of "
                         f"{', '.join(POLICY_NAMES)} (add :KEY=VALUE for its keywords; PPO "
                         "runs go with --ppo DIR)")
    kwargs: dict[str, Any] = {}
    for part in filter(None, (p.strip() for p in rest.split(","))):
        key, sep, value = part.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"--policy {text!r}: keywords are KEY=VALUE, got {part!r}")
        kwargs[key.strip()] = _kw_value(value.strip())
    if name == "paper" and set(kwargs) == {"variant"}:
        label = "paper" if kwargs["variant"] == "firmware" else f"paper({kwargs['variant']})"
    elif kwargs:
        label = f"{name}({','.join(f'{k}={v}' for k, v in kwargs.items())})"
    else:
        label = name
    return PolicyRuns(label, (("-", name, tuple(sorted(kwargs.items()))),))


def seed_dirs(path: str | os.PathLike) -> list[tuple[int, Path]]:
    """``(seed, OUT/seed<S>)`` of the seed folders under ``path`` (by seed)."""
    path = Path(path)
    if not path.is_dir():
        return []
    found = [(int(m.group(1)), p) for p in path.iterdir()
             if p.is_dir() and (m := SEED_DIR.fullmatch(p.name))]
    return sorted(found)


def ppo_runs(path: str | os.PathLike, label: str | None = None,
             sampling: str | None = None, exported: bool = False,
             rounded: bool = False) -> PolicyRuns:
    """A PPO policy: a multi-seed directory (``DIR/seed<S>/model.zip``: one run per seed) or
    one run directory / model ``.zip``. ``sampling``: how it acts (``PPOPolicy``'s
    ``sampling``; None: the run's ``deploy_sampling``), added to the label as ``[MODE]``;
    ``exported``: as its firmware export acts instead (``exported:DIR``, the integer network,
    :mod:`kilo_env.firmware.twin`), labelled ``[exported]``; ``rounded``: the float network
    acting as deployed on the robots' rounded observations (``exported:DIR`` with
    ``network="float"``), labelled ``[rounded]``.
    ValueError when it holds no model, or a seed folder has no final model yet (finish it
    with ``kilo-env protocol train``)."""
    path = Path(path)
    label = label or f"ppo({path.name or path})"
    kw: tuple[tuple[str, Any], ...] = ()
    if sampling is not None:
        from kilo_env.training.config import SAMPLING_MODES

        if sampling not in SAMPLING_MODES:
            raise ValueError(f"--ppo-sampling must be one of {SAMPLING_MODES}, got "
                             f"{sampling!r}")
        label, kw = f"{label}[{sampling}]", (("sampling", sampling),)
    kind = "ppo"
    if exported and rounded:
        raise ValueError("pass either exported or rounded, not both")
    if exported or rounded:
        if sampling is not None:
            raise ValueError("--exported / --rounded act as deployed: they take no "
                             "--ppo-sampling")
        kind, label = "exported", f"{label}[{'exported' if exported else 'rounded'}]"
        if rounded:
            kw = (("network", "float"),)
    seeds = seed_dirs(path)
    if seeds:
        missing = [str(d) for _, d in seeds if not (d / "model.zip").is_file()]
        if missing:
            raise ValueError(f"--ppo {path}: {', '.join(missing)} has no model.zip yet (a "
                             "seed not finished: rerun kilo-env protocol train)")
        return PolicyRuns(label, tuple((f"seed{s}", f"{kind}:{d}", kw) for s, d in seeds))
    if (path.is_dir() and (path / "model.zip").is_file()) or (path.is_file()
                                                              and path.suffix == ".zip"):
        return PolicyRuns(label, (("-", f"{kind}:{path}", kw),))
    raise ValueError(f"--ppo {path}: no PPO model (expected DIR/seed<S>/model.zip, "
                     "DIR/model.zip or a model .zip)")


# ================================================================================ evaluation
@dataclass
class ProtocolResult:
    """Every policy's per-episode scores on one suite and the statistics of them."""

    suite: Any
    seed: int
    reference: str
    policies: list[PolicyRuns]
    scores: dict[str, dict[str, dict[str, list[float]]]]
    """``{policy label: {run: {field: [score of episode k, ...]}}}``."""
    reps: int = 10_000
    size: float = 0.95
    stats: dict[str, dict[str, Any]] = field(default_factory=dict)

    def array(self, label: str) -> np.ndarray:
        """``(runs x episodes, fields)``: row ``r * E + k`` is run ``r``, episode ``k``."""
        fields = self.suite.field_names
        runs = self.scores[label]
        return np.array([[runs[r][f][k] for f in fields]
                         for r in runs for k in range(self.suite.episodes)], dtype=np.float64)

    def compute(self) -> dict[str, dict[str, Any]]:
        """Point estimates and intervals of every policy (one bootstrap generator, drawn in
        policy order, so the numbers are reproducible from ``seed``)."""
        rng = _rng(self.seed)
        ref = self.array(self.reference)
        out = {}
        for p in self.policies:
            a = self.array(p.label)
            st: dict[str, Any] = {
                "runs": len(p.runs), "samples_per_field": int(a.shape[0]),
                "mean": aggregate_mean(a),
                "mean_ci": list(stratified_bootstrap_ci(a, "mean", rng, self.reps, self.size)),
                "iqm": aggregate_iqm(a),
                "iqm_ci": list(stratified_bootstrap_ci(a, "iqm", rng, self.reps, self.size)),
            }
            if p.label == self.reference:
                st["poi"], st["poi_ci"] = None, None
            else:
                st["poi"] = probability_of_improvement(a, ref)
                st["poi_ci"] = list(poi_ci(a, ref, rng, self.reps, self.size))
            out[p.label] = st
        self.stats = out
        return out

    def to_dict(self) -> dict[str, Any]:
        s = self.suite
        rows = [{"policy": p.label, "run": run, "field": f, "episode": k,
                 "value": self.scores[p.label][run][f][k]}
                for p in self.policies for run, _, _ in p.runs
                for f in s.field_names for k in range(s.episodes)]
        return {
            "protocol": "Agarwal et al. 2021: mean and IQM with stratified-bootstrap "
                        "percentile intervals (strata = fields), probability of improvement "
                        "over the reference (lower is better)",
            "metric": PROTOCOL_METRIC, "lower_is_better": True,
            "suite": s.to_dict(), "seed": self.seed,
            "field_seeds": {f.name: s.field_seed(self.seed, f.index) for f in s.fields},
            "bootstrap": {"reps": self.reps, "interval": self.size,
                          "generator": f"numpy default_rng(SeedSequence([{self.seed}, "
                                       f"{BOOTSTRAP_STREAM}]))"},
            "reference": self.reference,
            "policies": {p.label: {"runs": {run: {"policy": spec, "kwargs": dict(kw)}
                                            for run, spec, kw in p.runs}}
                         for p in self.policies},
            "stats": self.stats,
            "episodes": rows,
        }


def evaluate_protocol(policies: Sequence[PolicyRuns], suite_name: str, seed: int = 0,
                      episodes: int = MIN_EPISODES, reference: str = "paper",
                      max_cycles: int | None = None, robots: int | None = None,
                      fields: Sequence[str] | None = None, reps: int = 10_000,
                      size: float = 0.95, workers: int | None = None,
                      progress: bool = True) -> ProtocolResult:
    """Play every run of every policy on the suite's episodes (``episodes`` >= 5 per field;
    ``max_cycles`` / ``robots`` / ``fields`` override the suite's) and compute the
    statistics. ``reference``: the label the probability of improvement is against."""
    from kilo_env.baselines.experiments.suites import run_suites, suite

    if not isinstance(episodes, int) or episodes < MIN_EPISODES:
        raise ValueError(f"--episodes must be >= {MIN_EPISODES} (the protocol's minimum per "
                         f"field), got {episodes!r}")
    _check_ci(reps, size)
    labels = [p.label for p in policies]
    if len(set(labels)) != len(labels):
        raise ValueError(f"each policy may be given once, got {labels}")
    if reference not in labels:
        raise ValueError(f"the reference policy {reference!r} is not among {labels}")
    s = suite(suite_name).with_overrides(episodes=episodes, max_cycles=max_cycles,
                                         robots=robots, fields=fields)
    specs = [spec for p in policies for spec in p.specs()]
    results = run_suites(specs, [s], seed=seed, workers=workers, progress=progress)[s.name]
    scores: dict[str, dict[str, dict[str, list[float]]]] = {}
    for p in policies:
        scores[p.label] = {}
        for run, _, _ in p.runs:
            evals = results[f"{p.label}/{run}"].evaluations
            scores[p.label][run] = {f: [float(fin[PROTOCOL_METRIC]) for fin in evals[f].finals]
                                    for f in s.field_names}
    result = ProtocolResult(s, int(seed), reference, list(policies), scores, reps, size)
    result.compute()
    return result


# ================================================================================ output
def _ci(point: float | None, ci: Sequence[float] | None) -> str:
    if point is None:
        return "(reference)"
    return f"{point:.3f} [{ci[0]:.3f}, {ci[1]:.3f}]"


def format_protocol_table(result: ProtocolResult) -> str:
    """A Markdown table: per policy its runs, samples, mean, IQM and PoI with intervals."""
    s = result.suite
    pct = f"{100 * result.size:g} %"
    head = (f"suite {s.name} v{s.version}, seed {result.seed}: {len(s.fields)} fields x "
            f"{s.episodes} episodes, {s.robots} robots, {s.max_cycles} steps; final spatial "
            f"E_A / Var_ROI (lower is better) over (seed x field x episode); [{pct} "
            f"stratified-bootstrap interval, {result.reps} resamples]; PoI: probability "
            f"of improvement over {result.reference}")
    header = ["policy", "seeds", "n / field", "mean", "IQM", f"PoI vs {result.reference}"]
    rows = [[label, str(st["runs"]), str(st["samples_per_field"]),
             _ci(st["mean"], st["mean_ci"]), _ci(st["iqm"], st["iqm_ci"]),
             _ci(st["poi"], st["poi_ci"])] for label, st in result.stats.items()]
    widths = [max(len(r[c]) for r in [header, *rows]) for c in range(len(header))]

    def line(cells: list[str]) -> str:
        return "| " + " | ".join(c.ljust(w) if i == 0 else c.rjust(w)
                                 for i, (c, w) in enumerate(zip(cells, widths, strict=True))) + " |"

    rule = "|" + "|".join("-" * (w + 2) for w in widths) + "|"
    return "\n".join([head, "", line(header), rule, *[line(r) for r in rows]])


def plot_protocol(result: ProtocolResult, path: str | os.PathLike) -> Path | None:
    """Point estimates with interval bars per policy: mean, IQM, PoI; None (nothing
    written) without matplotlib."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        import warnings

        warnings.warn("matplotlib is not installed: no protocol plot", stacklevel=2)
        return None
    labels = list(result.stats)
    y = np.arange(len(labels))[::-1]
    panels = (("mean", "mean E_A spatial / Var_ROI"), ("iqm", "IQM E_A spatial / Var_ROI"),
              ("poi", f"P(improvement over {result.reference})"))
    fig, axes = plt.subplots(1, 3, figsize=(12, 1.2 + 0.45 * len(labels)), sharey=True)
    for ax, (key, title) in zip(axes, panels, strict=True):
        for yi, label in zip(y, labels, strict=True):
            st = result.stats[label]
            if st[key] is None:
                continue
            lo, hi = st[f"{key}_ci"]
            ax.errorbar([st[key]], [yi], xerr=[[st[key] - lo], [hi - st[key]]], fmt="o",
                        capsize=4, color=f"C{labels.index(label) % 10}")
        if key == "poi":
            ax.axvline(0.5, color="grey", ls="--", lw=0.8)
            ax.set_xlim(0, 1)
        ax.set_title(title, fontsize=9)
        ax.grid(axis="x", alpha=0.3)
    axes[0].set_yticks(y, labels, fontsize=8)
    fig.suptitle(f"suite {result.suite.name}: {result.suite.episodes} episodes per field, "
                 f"{100 * result.size:g} % stratified-bootstrap intervals", fontsize=9)
    fig.tight_layout()
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=90)
    plt.close(fig)
    return path


def protocol_output_names(suite: str) -> tuple[str, str, str]:
    """The files :func:`write_protocol_outputs` writes for ``suite``: ``.md``, ``.json``,
    ``.png``."""
    return tuple(f"protocol_{suite}.{ext}" for ext in ("md", "json", "png"))


def write_protocol_outputs(result: ProtocolResult, out_dir: str | os.PathLike
                           ) -> tuple[Path, Path, Path | None]:
    """``OUT/protocol_SUITE.md``, ``.json`` (every per-episode score) and ``.png``, written
    as one unit (:func:`~kilo_env.atomic.atomic_unit`)."""
    out = Path(out_dir)
    md, js, png_name = (out / n for n in protocol_output_names(result.suite.name))
    with atomic_unit():
        with atomic_write(js) as fh:
            json.dump(result.to_dict(), fh, indent=2)
            fh.write("\n")
        with atomic_write(md) as fh:
            fh.write(format_protocol_table(result) + "\n")
        png = plot_protocol(result, png_name)
    return md, js, png


# ================================================================================ training
def parse_seeds(text: str) -> list[int]:
    """``"0,1,2"`` -> ``[0, 1, 2]``; ValueError naming the problem (none, not an integer
    >= 0, a repeat)."""
    parts = [p.strip() for p in str(text).split(",")]
    if not any(parts):
        raise ValueError("--seeds: give at least one seed, e.g. --seeds 0,1,2")
    seeds = []
    for p in parts:
        if not re.fullmatch(r"\d+", p):
            raise ValueError(f"--seeds: {p!r} is not an integer >= 0 (give e.g. 0,1,2)")
        seeds.append(int(p))
    repeats = sorted({s for s in seeds if seeds.count(s) > 1})
    if repeats:
        raise ValueError(f"--seeds: seed(s) {', '.join(map(str, repeats))} given twice")
    return seeds


def _seed_state(run_dir: Path, total_steps: int) -> str:
    """``"done"``, ``"partial"`` (checkpoints or a config: resume) or ``"new"``."""
    from kilo_env.training.checkpoint import (
        CONFIG_FILE,
        MODEL_FILE,
        SUMMARY_FILE,
        existing_checkpoints,
        read_json,
    )

    summary = read_json(run_dir / SUMMARY_FILE) or {}
    steps = summary.get("num_timesteps")
    if (run_dir / MODEL_FILE).is_file() and isinstance(steps, int) and steps >= total_steps:
        return "done"
    if existing_checkpoints(run_dir) or (run_dir / CONFIG_FILE).is_file():
        return "partial"
    return "new"


def train_seeds(config: Any, seeds: Sequence[int], out_dir: str | os.PathLike,
                progress: bool = True, say: Callable[[str], None] | None = None,
                tensorboard: bool = True, callbacks: Sequence[Any] = ()) -> list[Path]:
    """Train ``config`` once per seed, one after another, into ``out_dir/seed<S>``; a seed
    whose final model reaches ``total_steps`` is skipped, one with checkpoints (or a saved
    config) is resumed (its saved config must match, as for ``train --resume``). ``say``
    gets one progress line per seed (default: stdout). Returns the final models."""
    from kilo_env.training.config import TrainConfig
    from kilo_env.training.train import train

    seeds = parse_seeds(",".join(map(str, seeds))) if seeds else parse_seeds("")
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} is a file, not a folder")
    say = say or (lambda text: print(text, flush=True))
    models = []
    for i, s in enumerate(seeds, 1):
        cfg = TrainConfig.from_dict({**config.to_dict(), "seed": int(s)})
        run_dir = out / f"seed{s}"
        state = _seed_state(run_dir, cfg.total_steps)
        head = f"seed {s} ({i}/{len(seeds)})"
        if state == "done":
            say(f"{head}: finished before, skipped ({run_dir / 'model.zip'})")
            models.append(run_dir / "model.zip")
            continue
        say(f"{head}: {'resuming' if state == 'partial' else 'training'} "
            f"{cfg.total_steps:,} agent-steps in {run_dir}")
        t0 = time.perf_counter()
        models.append(train(cfg, run_dir, resume=state == "partial", progress=progress,
                            tensorboard=tensorboard, callbacks=callbacks))
        say(f"{head}: done in {time.perf_counter() - t0:.0f} s -> {models[-1]}")
    return models
