"""Named, versioned evaluation suites: fixed fields, fixed episode seeds, one score table.

A :class:`Suite` is a name, a version, a tuple of :class:`SuiteField` (name, field as data,
why it is there), episodes per field, robots and episode length. Presets (:func:`suite`):

- ``paper`` -- the paper's radial and ramp fields;
- ``train`` -- 8 fields drawn once from ``field_distribution("train")`` with a generator seeded
  from the suite's name and version (the same 8 fields on every machine);
- ``test``  -- the held-out fields of :func:`kilo_env.fields.held_out_fields` (shapes and
  levels the training distribution never produces; each says why).

Seeds: episode ``k`` of field ``i`` plays ``EpisodeTask(seed=field_seed(seed, i), index=k)``,
i.e. env and policy seeded with ``episode_seed(field_seed(seed, i), k)``, where
:meth:`Suite.field_seed` hashes ``(seed, suite name, version, i)``. A suite's result thus
depends only on the suite (name, version), the policy and the seed -- not on which other
fields, episodes or policies run with it, nor on the worker count.

Fields travel as data: every field is a preset name (``"radial"``) or
:func:`kilo_env.fields.field_to_dict` output (light models and images), which the env accepts
as ``field=`` and :func:`kilo_env.fields.field_from_dict` turns back into only its own types.
Workers and the episode cache (:mod:`.sweep`) see plain JSON.

:func:`run_suite` / :func:`run_suites` run the episodes with the harness's episode tasks
(:class:`~.sweep.EpisodeTask` on :func:`~.sweep.run_tasks`: local processes or Ray, with the
episode cache), all policies and fields in one pool, and score the final step of every
episode: spatial and information accuracy errors (normalised by the field's ROI variance),
robots in the giant component and in the ROI, per field (mean over episodes) and the mean over
fields. :func:`format_suite_tables`, :func:`write_suite_json` and :func:`plot_suite` print and
save them.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np

from kilo_env.atomic import atomic_path, atomic_unit, atomic_write
from kilo_env.baselines.experiments.harness import Evaluation, summarise
from kilo_env.checks import int_at_least

__all__ = [
    "METRICS",
    "SUITE_NAMES",
    "PolicySpec",
    "Suite",
    "SuiteField",
    "SuiteResult",
    "format_suite_table",
    "format_suite_tables",
    "parse_suite_names",
    "plot_suite",
    "run_suite",
    "run_suites",
    "suite",
    "write_suite_json",
    "write_suite_outputs",
]

METRICS = (
    ("spatial_accuracy_error_norm", "E_A spatial"),
    ("accuracy_error_norm", "E_A info"),
    ("giant_component", "giant"),
    ("robots_in_roi", "in ROI"),
)
"""``(metric of env.metrics(), column title)`` of the score; errors / Var_ROI(field), counts
in robots; final step, mean over episodes."""

SUITE_NAMES = ("paper", "train", "test")


# ============================================================================ suites
@dataclass(frozen=True)
class SuiteField:
    """One fixed field of a suite."""

    name: str
    spec: str | dict[str, Any]
    """The field as data: a preset name (``kilo_env.fields.FIELD_NAMES``) or
    :func:`kilo_env.fields.field_to_dict` output; passed to the env as ``field=``."""
    reason: str
    """Why it is in the suite."""
    index: int
    """Its position in the full suite: seeds use it, so a subset keeps every field's seeds."""

    def build(self):
        """The :class:`~kilo_env.fields.Field` itself."""
        from kilo_env.fields import field_from_dict, make_field

        return make_field(self.spec) if isinstance(self.spec, str) else field_from_dict(self.spec)

    def __hash__(self) -> int:
        return hash((self.name, self.index, json.dumps(self.spec, sort_keys=True)))


@dataclass(frozen=True)
class Suite:
    """A named, versioned set of fixed fields with fixed episode seeds (module docstring)."""

    name: str
    version: int
    fields: tuple[SuiteField, ...]
    episodes: int = 3
    """Episodes per field."""
    robots: int = 40
    """Robots per swarm [paper: 40]."""
    max_cycles: int = 1000
    """Control steps (1 s each) per episode [paper: 1000]."""
    description: str = ""

    def __post_init__(self) -> None:
        if not self.fields:
            raise ValueError(f"suite {self.name!r} has no fields")
        names = [f.name for f in self.fields]
        if len(set(names)) != len(names):
            raise ValueError(f"suite {self.name!r}: field names must be unique, got {names}")
        int_at_least("episodes", self.episodes, 1)
        int_at_least("robots", self.robots, 1)
        int_at_least("max_cycles", self.max_cycles, 1)

    @property
    def field_names(self) -> tuple[str, ...]:
        return tuple(f.name for f in self.fields)

    def field_seed(self, seed: int, index: int) -> int:
        """The run seed of field ``index``: a hash of ``(seed, name, version, index)``."""
        text = json.dumps([int(seed), self.name, int(self.version), int(index)])
        return int.from_bytes(hashlib.sha256(text.encode()).digest()[:4], "little") >> 1

    def env_kwargs(self, f: SuiteField) -> dict[str, Any]:
        return {"n_robots": self.robots, "max_cycles": self.max_cycles, "field": f.spec}

    def episode_task(self, spec: str, f: SuiteField, seed: int, k: int,
                     policy_kwargs: dict[str, Any] | None = None, record_every: int | None = None,
                     fingerprint: str = "") -> Any:
        """Episode ``k`` of field ``f`` under evaluation seed ``seed`` as an
        :class:`~.sweep.EpisodeTask` of the policy ``spec`` (module docstring: its seeds);
        ``record_every`` defaults to the episode length (the first and the final step)."""
        from kilo_env.baselines.experiments.sweep import EpisodeTask

        return EpisodeTask(spec, self.env_kwargs(f), self.field_seed(seed, f.index), k,
                           dict(policy_kwargs or {}),
                           self.max_cycles if record_every is None else record_every,
                           fingerprint)

    def with_overrides(self, episodes: int | None = None, max_cycles: int | None = None,
                       robots: int | None = None,
                       fields: Sequence[str] | None = None) -> Suite:
        """The same suite with fewer/more episodes, shorter episodes, another swarm size or a
        subset of its fields (by name; every field keeps its seeds)."""
        chosen = self.fields
        if fields is not None:
            unknown = sorted(set(fields) - set(self.field_names))
            if unknown:
                raise ValueError(f"suite {self.name!r} has no field(s) {unknown}; it has "
                                 f"{list(self.field_names)}")
            chosen = tuple(f for f in self.fields if f.name in set(fields))
        return dataclasses.replace(
            self, fields=chosen,
            episodes=self.episodes if episodes is None else episodes,
            max_cycles=self.max_cycles if max_cycles is None else max_cycles,
            robots=self.robots if robots is None else robots)

    def describe(self) -> str:
        """A readable, multi-line description."""
        lines = [f"suite {self.name!r} v{self.version}: {len(self.fields)} fields x "
                 f"{self.episodes} episodes, {self.robots} robots, {self.max_cycles} steps "
                 f"of 1 s" + (f" -- {self.description}" if self.description else "")]
        width = max(len(f.name) for f in self.fields)
        for f in self.fields:
            lines.append(f"  {f.index:2d} {f.name:<{width}}  {f.reason}")
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able: everything that defines the suite's episodes."""
        return {"name": self.name, "version": self.version, "episodes": self.episodes,
                "robots": self.robots, "max_cycles": self.max_cycles,
                "description": self.description,
                "fields": [{"name": f.name, "index": f.index, "reason": f.reason,
                            "spec": f.spec} for f in self.fields]}


def _seed_of(name: str, version: int) -> int:
    digest = hashlib.sha256(json.dumps([name, version]).encode()).digest()
    return int.from_bytes(digest[:8], "little")


def _paper() -> Suite:
    fields = (SuiteField("radial", "radial", "the paper's radial field (a centred cone; "
                         "Figs. 3-5)", 0),
              SuiteField("ramp", "ramp", "the paper's ramp along the diagonal (Fig. 6)", 1))
    return Suite("paper", 1, fields, description="the paper's two fields")


TRAIN_SUITE_FIELDS = 8


def _train() -> Suite:
    from kilo_env.fields import field_distribution, field_to_dict

    name, version = "train", 1
    rng = np.random.default_rng(_seed_of(name, version))
    models = field_distribution("train").sample(rng, TRAIN_SUITE_FIELDS)
    fields = tuple(
        SuiteField(f"{i}_{m.name}", field_to_dict(m),
                   f"draw {i} of field_distribution('train'): a {m.name} field, "
                   f"z_gt {m.z_gt(0.0):.0f}", i)
        for i, m in enumerate(models))
    return Suite(name, version, fields,
                 description="fixed draws of the training distribution (in-distribution)")


def _test() -> Suite:
    from kilo_env.fields import field_to_dict, held_out_fields

    fields = tuple(SuiteField(h.name, field_to_dict(h.field), h.reason, i)
                   for i, h in enumerate(held_out_fields()))
    return Suite("test", 2, fields,
                 description="held-out fields the training distribution never produces")


@cache
def _presets() -> dict[str, Suite]:
    return {"paper": _paper(), "train": _train(), "test": _test()}


def suite(name: str | Suite) -> Suite:
    """A preset suite by name (:data:`SUITE_NAMES`), or a Suite itself."""
    if isinstance(name, Suite):
        return name
    if name not in SUITE_NAMES:
        raise ValueError(f"unknown suite {name!r}; choose one of {', '.join(SUITE_NAMES)}")
    return _presets()[name]


def parse_suite_names(values: Sequence[str]) -> list[str]:
    """``["paper,test", "train"]`` -> ``["paper", "test", "train"]`` (checked, no repeats)."""
    names: list[str] = []
    for value in values:
        for part in str(value).split(","):
            part = part.strip()
            if not part:
                continue
            suite(part)  # raises for an unknown name
            if part not in names:
                names.append(part)
    if not names:
        raise ValueError(f"no suite named; choose one of {', '.join(SUITE_NAMES)}")
    return names


# ============================================================================ running
@dataclass(frozen=True)
class PolicySpec:
    """A policy to score: a display label, a :func:`kilo_env.baselines.make_policy` spec
    (``paper``, ``level``, ``ppo:PATH``, ...) and its keywords."""

    label: str
    spec: str
    kwargs: dict[str, Any] = field(default_factory=dict)

    def __hash__(self) -> int:
        return hash((self.label, self.spec, json.dumps(self.kwargs, sort_keys=True)))


@dataclass
class SuiteResult:
    """One policy on one suite."""

    suite: Suite
    policy: PolicySpec
    seed: int
    evaluations: dict[str, Evaluation]
    """Per field name: the harness's :class:`Evaluation` (finals of every episode)."""

    def per_field(self) -> dict[str, dict[str, dict[str, float]]]:
        """``{field: {metric: {mean, std, min, max}}}`` over the episodes."""
        return {name: summarise(ev.finals) for name, ev in self.evaluations.items()}

    def mean(self) -> dict[str, float]:
        """``{metric: mean over fields of the per-field episode means}`` (:data:`METRICS`)."""
        per = self.per_field()
        return {key: float(np.mean([per[f][key]["mean"] for f in per])) for key, _ in METRICS}

    def score(self, metric: str = "spatial_accuracy_error_norm") -> float:
        """The suite's score: the mean over fields of ``metric`` (lower is better for
        errors)."""
        return self.mean()[metric]

    def to_dict(self) -> dict[str, Any]:
        per = self.per_field()
        return {"label": self.policy.label, "policy": self.policy.spec,
                "policy_kwargs": self.policy.kwargs, "seed": self.seed,
                "fields": {f: {"z_gt": st["z_gt"]["mean"],
                               **{k: st[k] for k, _ in METRICS}} for f, st in per.items()},
                "mean": self.mean()}


def _as_spec(policy: str | PolicySpec, policy_kwargs: dict[str, Any] | None) -> PolicySpec:
    if isinstance(policy, PolicySpec):
        if policy_kwargs:
            raise ValueError("policy_kwargs go with a policy name, not a PolicySpec")
        return policy
    if not isinstance(policy, str):
        raise ValueError(f"policy must be a make_policy name or a PolicySpec, got {policy!r}")
    return PolicySpec(policy, policy, dict(policy_kwargs or {}))


def _check_policy(p: PolicySpec, env_kwargs: dict[str, Any]) -> None:
    """Bad names, keywords or model paths fail here, not in a worker."""
    import kilo_env
    from kilo_env.baselines import make_policy, policy_kinds

    if ":" in p.spec:
        kind, path = p.spec.split(":", 1)
        if kind not in policy_kinds():
            raise ValueError(f"unknown policy {p.spec!r}")
        if not path or not Path(path).exists():
            raise ValueError(f"policy {p.spec!r}: {path!r} does not exist")
        return
    env = kilo_env.parallel_env(**env_kwargs)
    try:
        make_policy(p.spec, env=env, **p.kwargs)
    finally:
        env.close()


def run_suites(policies: Sequence[str | PolicySpec], suites: Sequence[str | Suite],
               seed: int = 0, workers: int | None = 1, progress: bool = True,
               cache_dir: str | os.PathLike | None = None, backend: str = "process",
               address: str | None = None) -> dict[str, dict[str, SuiteResult]]:
    """Every policy on every suite, all episodes in one pool of workers:
    ``{suite name: {policy label: SuiteResult}}``. Each policy plays the same episodes
    (module docstring); ``workers`` / ``backend`` / ``address`` / ``cache_dir``: as
    :func:`~.harness.evaluate`."""
    from kilo_env.baselines.experiments.sweep import policy_fingerprint, run_tasks

    specs = [_as_spec(p, None) for p in policies]
    labels = [p.label for p in specs]
    if len(set(labels)) != len(labels):
        raise ValueError(f"policy labels must be unique, got {labels}")
    chosen = [suite(s) for s in suites]
    if len({s.name for s in chosen}) != len(chosen):
        raise ValueError("each suite may be given once")
    for p in specs:
        _check_policy(p, chosen[0].env_kwargs(chosen[0].fields[0]))
    tasks, where = [], []
    for s in chosen:
        for p in specs:
            fingerprint = policy_fingerprint(p.spec)
            for f in s.fields:
                for k in range(s.episodes):
                    tasks.append(s.episode_task(p.spec, f, seed, k, p.kwargs,
                                                fingerprint=fingerprint))
                    where.append((s.name, p.label, f.name))
    from tqdm import tqdm

    with tqdm(total=len(tasks), desc="suite episodes", unit="episode", disable=not progress,
              leave=False) as bar:  # closed on errors too
        outcomes = run_tasks(tasks, workers=workers, backend=backend, address=address,
                             cache_dir=cache_dir, on_done=lambda task, out: bar.update(1))
    out: dict[str, dict[str, SuiteResult]] = {}
    for s in chosen:
        out[s.name] = {}
        for p in specs:
            evals = {f.name: Evaluation(p.label, {"suite": s.name, "version": s.version,
                                                  "field": f.name, "n_robots": s.robots,
                                                  "max_cycles": s.max_cycles},
                                        s.episodes, s.field_seed(seed, f.index))
                     for f in s.fields}
            out[s.name][p.label] = SuiteResult(s, p, int(seed), evals)
    for (sname, label, fname), outcome in zip(where, outcomes, strict=True):
        out[sname][label].evaluations[fname].finals.append(outcome.final)
    return out


def run_suite(policy_spec: str | PolicySpec, suite_: str | Suite, seed: int = 0,
              workers: int | None = 1, progress: bool = True,
              cache_dir: str | os.PathLike | None = None,
              policy_kwargs: dict[str, Any] | None = None, backend: str = "process",
              address: str | None = None) -> SuiteResult:
    """One policy (a :func:`~kilo_env.baselines.make_policy` name with ``policy_kwargs``, or a
    :class:`PolicySpec`) on one suite (a name of :data:`SUITE_NAMES` or a :class:`Suite`)."""
    p = _as_spec(policy_spec, policy_kwargs)
    s = suite(suite_)
    return run_suites([p], [s], seed=seed, workers=workers, progress=progress,
                      cache_dir=cache_dir, backend=backend, address=address)[s.name][p.label]


# ============================================================================ output
def _fmt(key: str, value: float) -> str:
    return f"{value:.1f}" if key in ("giant_component", "robots_in_roi", "z_gt") \
        else f"{value:.3f}"


def _table(header: list[str], rows: list[list[str]]) -> str:
    widths = [max(len(r[c]) for r in [header, *rows]) for c in range(len(header))]

    def line(cells: list[str]) -> str:
        return "  ".join(c.ljust(w) if i == 0 else c.rjust(w)
                         for i, (c, w) in enumerate(zip(cells, widths, strict=True)))

    rule = "  ".join("-" * w for w in widths)
    return "\n".join([line(header), rule, *[line(r) for r in rows[:-1]], rule,
                      line(rows[-1])])


def _title(s: Suite, seed: int) -> str:
    return (f"suite {s.name} v{s.version}, seed {seed}: {len(s.fields)} fields x "
            f"{s.episodes} episodes, {s.robots} robots, {s.max_cycles} steps; final step, "
            "mean over episodes (errors / Var_ROI(field), counts in robots)")


def format_suite_table(result: SuiteResult) -> str:
    """One policy: rows = fields + ``mean``, columns = z_gt and :data:`METRICS`."""
    per = result.per_field()
    header = ["field", "z_gt"] + [t for _, t in METRICS]
    rows = [[f, _fmt("z_gt", st["z_gt"]["mean"])]
            + [_fmt(k, st[k]["mean"]) for k, _ in METRICS] for f, st in per.items()]
    mean = result.mean()
    rows.append(["mean", ""] + [_fmt(k, mean[k]) for k, _ in METRICS])
    return (f"{_title(result.suite, result.seed)}\npolicy {result.policy.label}\n"
            + _table(header, rows))


def format_suite_tables(results: dict[str, SuiteResult]) -> str:
    """Several policies on one suite: one table per metric, rows = fields + ``mean``, one
    column per policy (a single policy: :func:`format_suite_table`)."""
    if len(results) == 1:
        return format_suite_table(next(iter(results.values())))
    first = next(iter(results.values()))
    pers = {label: r.per_field() for label, r in results.items()}
    means = {label: r.mean() for label, r in results.items()}
    labels = list(results)
    blocks = [_title(first.suite, first.seed)]
    for key, title in METRICS:
        header = [title] + labels
        rows = [[f] + [_fmt(key, pers[lb][f][key]["mean"]) for lb in labels]
                for f in first.suite.field_names]
        rows.append(["mean"] + [_fmt(key, means[lb][key]) for lb in labels])
        blocks.append(_table(header, rows))
    return "\n\n".join(blocks)


def write_suite_json(results: dict[str, SuiteResult], path: str | os.PathLike) -> Path:
    """The suite (fields as data, seeds) and every policy's per-field and mean scores, written
    atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    first = next(iter(results.values()))
    s = first.suite
    data = {"suite": s.to_dict(), "seed": first.seed,
            "field_seeds": {f.name: s.field_seed(first.seed, f.index) for f in s.fields},
            "metrics": dict(METRICS),
            "policies": {label: r.to_dict() for label, r in results.items()}}
    with atomic_write(path) as fh:
        json.dump(data, fh, indent=2)
        fh.write("\n")
    return path


def plot_suite(results: dict[str, SuiteResult], path: str | os.PathLike) -> Path | None:
    """Bars per field (and the mean) per policy: spatial E_A and the giant component; None
    (nothing written) without matplotlib."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        import warnings

        warnings.warn("matplotlib is not installed: no suite plot", stacklevel=2)
        return None
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    first = next(iter(results.values()))
    names = [*first.suite.field_names, "mean"]
    labels = list(results)
    width = 0.8 / len(labels)
    x = np.arange(len(names))
    panels = (("spatial_accuracy_error_norm", "E_A spatial / Var_ROI (lower is better)"),
              ("giant_component", f"robots in the giant component (of {first.suite.robots})"))
    fig_width = min(14.0, max(6.0, 0.3 * len(names) * len(labels) + 2.0))
    fig, axes = plt.subplots(2, 1, figsize=(fig_width, 7.0))
    for j, label in enumerate(labels):
        per, mean = results[label].per_field(), results[label].mean()
        for ax, (key, _) in zip(axes, panels, strict=True):
            values = [per[f][key]["mean"] for f in first.suite.field_names] + [mean[key]]
            ax.bar(x + (j - (len(labels) - 1) / 2) * width, values, width, label=label)
    for ax, (key, title) in zip(axes, panels, strict=True):
        ax.set_title(title, fontsize=10)
        ax.set_xticks(x, names, rotation=30, ha="right", fontsize=8)
        ax.grid(axis="y", alpha=0.3)
        if key != "giant_component":
            ax.set_yscale("symlog", linthresh=0.1)
    handles, texts = axes[0].get_legend_handles_labels()
    fig.legend(handles, texts, loc="upper center", ncol=min(len(labels), 5), fontsize=8,
               bbox_to_anchor=(0.5, 0.955), frameon=False)
    fig.suptitle(f"suite {first.suite.name} v{first.suite.version} "
                 f"({first.suite.episodes} episodes per field, seed {first.seed})", fontsize=10)
    fig.tight_layout(rect=(0.0, 0.0, 1.0, 0.92))
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=90)
    plt.close(fig)
    return path


def suite_output_names(name: str) -> tuple[str, str]:
    """The files :func:`write_suite_outputs` writes for suite ``name``."""
    return f"suite_{name}.json", f"suite_{name}.png"


def write_suite_outputs(results: dict[str, SuiteResult], out_dir: str | os.PathLike
                        ) -> tuple[Path, Path | None]:
    """``out_dir/suite_NAME.json`` and ``out_dir/suite_NAME.png``, as one unit
    (:func:`~kilo_env.atomic.atomic_unit`)."""
    js, png = suite_output_names(next(iter(results.values())).suite.name)
    out = Path(out_dir)
    with atomic_unit():
        return write_suite_json(results, out / js), plot_suite(results, out / png)
