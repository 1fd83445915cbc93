"""The experiments behind the paper's Figures 3-7 (docs/RESULTS.md), as data: no plotting.

Each ``figN_*`` function takes an :class:`ExperimentRunner` (which seeds, caches and counts
episodes) and its figure's settings, and returns plain rows (lists of dicts) ready for CSV.

Seeding: episode ``k`` of condition ``c`` of figure ``f`` is seeded with
``kilo_env.baselines.policy.episode_seed(seed, f * 1_000_000 + c * 1_000 + k)`` (env and
policy; the episode is a :class:`~.sweep.EpisodeTask` with that index), so a result depends
only on ``(seed, f, c, k)``, never on which figures or episodes run with it.
The collective runs of Fig. 6 use Fig. 5's condition, so they are the same episodes (and are
simulated once when both figures run).

Figure 4 runs the env's own estimate-update rule on static graphs: one
:class:`kilo_env.core.SwarmSim` whose swarms are the Monte Carlo runs (``B`` = runs), robots
placed uniformly at random in the ROI square (after ``reset``; the first step resolves any
contact), every robot ``Motion.STOP`` and ``Update.EQ1`` every step, ``p_success = 1``,
``distance_noise_mm = 0`` and ``light_noise = 0`` (each robot's sample is the same every
step, as in the paper's model simulation, so the graph and the dynamics are deterministic).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from kilo_env.actions import Motion, Update
from kilo_env.baselines.experiments.sweep import (
    RADIAL_BINS,
    EpisodeResult,
    EpisodeTask,
    register_cache_type,
    run_task,
    run_tasks,
)
from kilo_env.baselines.paper import VARIANT_DEFAULTS, VARIANTS
from kilo_env.baselines.policy import episode_seed
from kilo_env.checks import is_int
from kilo_env.config import SwarmConfig
from kilo_env.core import SwarmSim
from kilo_env.fields import ROI_HALF_WIDTH_M, make_field
from kilo_env.measure import CONSENSUS_THRESHOLD
from kilo_env.metrics import (
    connected_component_labels,
    estimation_errors,
    time_to_consensus,
    time_to_threshold,
)

__all__ = [
    "CHUNK_RESULT_KEYS",
    "CONSENSUS_DELTA",
    "ConsensusChunk",
    "EpisodeResult",
    "EpisodeTask",
    "ExperimentRunner",
    "RADIAL_BINS",
    "consensus_on_static_graphs",
    "fig3_dispersion",
    "fig3_plan",
    "final_network",
    "fig4_consensus",
    "fig4_plan",
    "fig5_radial",
    "fig5_plan",
    "fig6_control",
    "fig6_plan",
    "fig7_ramp",
    "fig7_plan",
    "radial_column",
    "run_study_task",
    "sample_square",
]

CONSENSUS_DELTA = CONSENSUS_THRESHOLD
"""The paper's steady-state threshold delta on the per-step change of the normalised precision
error (Fig. 4c): ``kilo_env.measure.CONSENSUS_THRESHOLD``, the env's ``time_to_consensus_s``."""
ROBOTS_PER_BATCH = 25_000
"""Fig. 4: most robots simulated at once (Monte Carlo runs are split into chunks)."""

# condition ids (the ``c`` of the episode index)
_DIFFUSION, _OTHER_VARIANT = 900, 901
_COLLECTIVE_RADIAL = 0
_RAMP = 0


def _index(figure: int, condition: int, run: int) -> int:
    if not 0 <= run < 1000 or not 0 <= condition < 1000:
        raise ValueError(f"run {run} / condition {condition} out of range 0..999")
    return figure * 1_000_000 + condition * 1_000 + run


# --------------------------------------------------------------------------- episodes


def simulate(task: EpisodeTask) -> EpisodeResult:
    """Play one episode of a study and record its metrics (:func:`~.sweep.run_task`)."""
    return run_task(task)


class ExperimentRunner:
    """Seeds, caches and counts episodes; ``on_episode(n)`` is told after every ``n`` done.

    :meth:`run` plays many tasks (:class:`~.sweep.EpisodeTask` episodes and Fig. 4's
    :class:`ConsensusChunk` s) at once on ``workers`` (:func:`~.sweep.run_tasks`:
    local processes or Ray at ``address``; finished tasks kept in ``cache_dir`` for resume);
    the ``fig*`` functions then find their results here. Results do not depend on the
    workers: every task is seeded on its own.
    """

    def __init__(self, seed: int = 0, on_episode: Callable[[int], None] | None = None,
                 workers: int | None = 1, backend: str = "process",
                 address: str | None = None, cache_dir: Any = None,
                 variant: str = "firmware"):
        if not is_int(seed):
            raise ValueError(f"seed must be an integer, got {seed!r}")
        if variant not in VARIANTS:
            raise ValueError(f"variant must be one of {VARIANTS}, got {variant!r}")
        self.variant = variant
        """The paper controller's variant of every ``"paper"`` episode (PaperParams.variant)."""
        self.seed = int(seed)
        self.on_episode = on_episode
        self.workers = workers
        self.backend = backend
        self.address = address
        self.cache_dir = cache_dir
        self._cache: dict[Any, Any] = {}

    def spec(self, figure: int, condition: int, run: int, *, policy: str, n_robots: int,
             field: str, steps: int, record_every: int, t_sw: int | None = None,
             paper: dict[str, Any] | None = None, radial: bool = False) -> EpisodeTask:
        """Run ``run`` of condition ``condition`` of figure ``figure``: ``policy``
        (``"paper"`` with PaperParams overrides ``paper``, ``"individual"`` with ``t_sw``
        exploration samples, ``"diffusion"``) for ``steps`` steps of ``n_robots`` robots on
        ``field``, recorded every ``record_every`` steps (and the radial distribution if
        ``radial``)."""
        policy_kwargs = dict(sorted((paper or {}).items()))
        if policy == "paper":
            policy_kwargs.setdefault("variant", self.variant)
            policy_kwargs = dict(sorted(policy_kwargs.items()))
        if t_sw is not None:
            policy_kwargs["t_sw"] = t_sw
        return EpisodeTask(policy, {"n_robots": n_robots, "field": field, "max_cycles": steps},
                           self.seed, _index(figure, condition, run), policy_kwargs,
                           record_every, phases=policy == "paper", radial=radial)

    def run(self, tasks: Iterable[Any]) -> list[Any]:
        """The results of ``tasks`` (episode specs and consensus chunks), running the ones
        not done yet on the runner's workers."""
        tasks = list(tasks)
        todo = list(dict.fromkeys(t for t in tasks if t not in self._cache))
        if todo:
            def done(task: Any, result: Any) -> None:
                self._cache[task] = result
                self.done(task_weight(task))

            run_tasks(todo, workers=self.workers, backend=self.backend, address=self.address,
                      cache_dir=self.cache_dir, on_done=done, fn=run_study_task)
        return [self._cache[t] for t in tasks]

    def episode(self, spec: EpisodeTask) -> EpisodeResult:
        return self.run([spec])[0]

    def done(self, n: int) -> None:
        if self.on_episode is not None and n:
            self.on_episode(n)


def task_weight(task: Any) -> int:
    """Progress units of a task: 1 per episode, the number of Monte Carlo runs per chunk."""
    return task.hi - task.lo if isinstance(task, ConsensusChunk) else 1


def run_study_task(task: Any) -> Any:
    """Run one task of a figure study (in whatever process this runs)."""
    if isinstance(task, EpisodeTask):
        return simulate(task)
    if isinstance(task, ConsensusChunk):
        return task.run()
    raise ValueError(f"not a study task: {task!r}")


def _rows(result: EpisodeResult, keys: Sequence[str] | None = None,
          **labels: Any) -> list[dict[str, Any]]:
    out = []
    for row in result.rows:
        values = row if keys is None else {k: row[k] for k in keys if k in row}
        out.append({**labels, **values})
    return out


# --------------------------------------------------------------------------- Figure 3

FIG3_KEYS = ("time_s", "coverage_area_m2", "mean_degree", "giant_component", "n_components",
             "robots_outside_giant", "robots_isolated", "robots_in_roi", "n_dispersing",
             "n_waiting")


def other_variant(variant: str) -> str:
    """The paper controller's other variant (Fig. 3 shows both for the largest swarm)."""
    return VARIANTS[1 - VARIANTS.index(variant)]


def variant_rule(variant: str) -> str:
    """The dispersion distance rule of a variant (Fig. 3's ``distance_rule`` label)."""
    return VARIANT_DEFAULTS[variant]["distance_rule"]


def fig3_plan(runner: ExperimentRunner, sizes: Sequence[int], runs: int, steps: int,
              record_every: int = 2) -> list[tuple[dict[str, Any], EpisodeTask]]:
    """(labels, spec) of every Fig. 3 episode: dispersion with the runner's variant of the
    paper controller for every size, diffusion for the largest size, and the other variant
    for the largest size (labelled with each variant's distance rule)."""
    plan = []
    n_max = max(sizes)
    main, other = runner.variant, other_variant(runner.variant)
    for n in sizes:
        for k in range(runs):
            spec = runner.spec(3, n, k, policy="paper", n_robots=n, field="radial", steps=steps,
                               record_every=record_every, paper={"dispersion_only": True})
            plan.append(({"condition": "dispersion", "distance_rule": variant_rule(main),
                          "n_robots": n, "run": k}, spec))
    for k in range(runs):
        spec = runner.spec(3, _DIFFUSION, k, policy="diffusion", n_robots=n_max,
                           field="radial", steps=steps, record_every=record_every)
        plan.append(({"condition": "diffusion", "distance_rule": "", "n_robots": n_max,
                      "run": k}, spec))
    for k in range(runs):
        spec = runner.spec(3, _OTHER_VARIANT, k, policy="paper", n_robots=n_max,
                           field="radial", steps=steps, record_every=record_every,
                           paper={"dispersion_only": True, "variant": other})
        plan.append(({"condition": "dispersion", "distance_rule": variant_rule(other),
                      "n_robots": n_max, "run": k}, spec))
    return plan


def fig3_dispersion(runner: ExperimentRunner, sizes: Sequence[int] = (10, 20, 30, 40),
                    runs: int = 5, steps: int = 300, record_every: int = 2
                    ) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Fig. 3: dispersion only. ``(timeseries, final_network)`` rows. Timeseries: condition,
    distance_rule, n_robots, run, then :data:`FIG3_KEYS` every ``record_every`` s.
    Final network (one row per episode): :func:`final_network` of the last positions."""
    rows, finals = [], []
    for labels, spec in fig3_plan(runner, sizes, runs, steps, record_every):
        res = runner.episode(spec)
        rows += _rows(res, FIG3_KEYS, **labels)
        finals.append({**labels, **final_network(res.positions)})
    return rows, finals


FINAL_LINK_RANGES_M = (0.10, 0.11, 0.12, 0.15)


def final_network(positions: np.ndarray) -> dict[str, Any]:
    """How a dispersed swarm is (dis)connected: giant component for the link ranges
    :data:`FINAL_LINK_RANGES_M`; at 10 cm the component sizes, isolated robots, the median
    gap between another component and the giant one; nearest-neighbour distances."""
    pts = np.asarray(positions, dtype=float)
    n = len(pts)
    d = np.hypot(*(pts[:, None, :] - pts[None, :, :]).transpose(2, 0, 1))
    np.fill_diagonal(d, np.inf)
    out: dict[str, Any] = {}
    for r in FINAL_LINK_RANGES_M:
        i, j = np.nonzero(np.triu(d < r, 1))
        labels = connected_component_labels(i, j, n)
        sizes = np.bincount(labels, minlength=n)
        out[f"giant_{round(r * 100)}cm"] = int(sizes.max())
        if r == FINAL_LINK_RANGES_M[0]:
            giant_label = int(np.argmax(sizes))
            giant = labels == giant_label
            comp = np.sort(sizes[sizes > 0])[::-1]
            # the gap between each other component and the giant component
            gaps = np.array([d[labels == lab][:, giant].min() for lab in np.unique(labels)
                             if lab != giant_label])
    nn = d.min(axis=1) * 1000.0
    out.update({
        "n_components": int(len(comp)), "component_sizes": " ".join(map(str, comp)),
        "isolated_robots": int(np.sum(comp == 1)),
        "gap_to_giant_median_mm": float(np.median(gaps) * 1000.0) if gaps.size else math.nan,
        "nn_distance_p10_mm": float(np.percentile(nn, 10)),
        "nn_distance_median_mm": float(np.median(nn)),
        "nn_distance_p90_mm": float(np.percentile(nn, 90)),
    })
    return out


# --------------------------------------------------------------------------- Figure 4


def sample_square(rng: np.random.Generator, n: int, half_width_m: float = ROI_HALF_WIDTH_M
                  ) -> np.ndarray:
    """``n`` points uniform in the square ``[-h, h]^2``, ``(n, 2)``."""
    return rng.uniform(-half_width_m, half_width_m, size=(n, 2))


def consensus_on_static_graphs(positions: np.ndarray, r_comm_m: float, max_steps: int,
                               field_name: str = "radial", delta: float = CONSENSUS_DELTA,
                               settle_steps: int = 10) -> dict[str, np.ndarray]:
    """Eq. 1 on the static graphs of ``positions`` ``(B, N, 2)`` with range ``r_comm_m``,
    through :class:`SwarmSim` (see the module docstring).

    Steps: one ``HOLD``/``STOP`` step (resolves contacts, senses light and messages where the
    robots now stand), one ``SAMPLE_RESTART`` step (estimate = own sample: time 0), then
    ``Update.EQ1`` every step until ``max_steps`` or until every run's per-step change of the
    normalised E_P has stayed below ``delta / 10`` for ``settle_steps`` steps.

    Returns arrays: ``ep`` ``(T + 1, B)`` normalised E_P at steps 0..T, ``t_ss`` ``(B,)``
    steps to steady state (:func:`kilo_env.metrics.time_to_consensus`, the env's
    ``time_to_consensus_s``: the first step ``t`` from which every change
    ``|E_P(t' + 1) - E_P(t')|`` is below ``delta`` to the end; NaN if the last one is not),
    ``t_ss_final`` ``(B,)`` (same, for ``|E_P(t) - E_P(T)|``), ``mean_degree``, ``lambda2``
    (second largest eigenvalue modulus of the averaging matrix of each static graph),
    ``connected`` (bool), ``n_contacts_moved`` (robots the first step moved by > 1 um).
    """
    pos = np.asarray(positions, dtype=np.float64)
    if pos.ndim != 3 or pos.shape[-1] != 2:
        raise ValueError(f"positions must have shape (B, N, 2), got {pos.shape}")
    b, n, _ = pos.shape
    # the paper's model simulation: every neighbour averaged (no robot's table limit)
    cfg = SwarmConfig(n_robots=n, field=field_name, r_comm_m=float(r_comm_m), p_success=1.0,
                      distance_noise_mm=0.0, light_noise=0.0, substeps=1,
                      max_senders=max(1, n - 1))
    sim = SwarmSim(cfg, n_swarms=b, max_neighbours=1)
    sim.reset(seed=0)
    sim.pos[:] = pos
    actions = np.zeros((b, n, 3), dtype=np.int64)
    actions[..., 0] = Motion.STOP
    actions[..., 1] = Update.HOLD
    sim.step(actions)  # contacts resolved; light and messages sensed at the placed positions
    moved = np.hypot(*(sim.pos - pos).transpose(2, 0, 1)) > 1e-6
    placed = sim.pos.copy()
    actions[..., 1] = Update.SAMPLE_RESTART
    sim.step(actions)
    z_gt, var = sim.field.z_gt(), sim.field.variance()
    ep = [estimation_errors(sim.estimate, z_gt)[1] / var]
    actions[..., 1] = Update.EQ1
    quiet = 0
    for _ in range(max_steps):
        sim.step(actions)
        ep.append(estimation_errors(sim.estimate, z_gt)[1] / var)
        quiet = quiet + 1 if np.max(np.abs(ep[-1] - ep[-2])) < 0.1 * delta else 0
        if quiet >= settle_steps:
            break
    if not np.array_equal(sim.pos, placed):
        raise RuntimeError("robots moved during the static-graph experiment")
    ep_arr = np.asarray(ep)  # (T + 1, B)
    steps = np.arange(ep_arr.shape[0], dtype=float)
    from_final = np.abs(ep_arr - ep_arr[-1])
    t_ss = np.array([time_to_consensus(steps, ep_arr[:, s], delta) for s in range(b)])
    t_ss_final = np.array([time_to_threshold(steps, from_final[:, s], delta) for s in range(b)])
    i, j = sim.links.i, sim.links.j
    degree = np.bincount(i, minlength=b * n) + np.bincount(j, minlength=b * n)
    mean_degree = degree.reshape(b, n).mean(axis=1)
    labels = connected_component_labels(i, j, b * n).reshape(b, n)
    connected = (labels == labels[:, :1]).all(axis=1)
    adj = np.zeros((b * n, n), dtype=bool)
    adj[i, j % n] = True
    adj[j, i % n] = True
    lam2 = _second_eigenvalues(adj.reshape(b, n, n))
    return {"ep": ep_arr, "t_ss": t_ss, "t_ss_final": t_ss_final, "mean_degree": mean_degree,
            "lambda2": lam2, "connected": connected, "n_contacts_moved": moved.sum(axis=1)}


def _second_eigenvalues(adj: np.ndarray) -> np.ndarray:
    """``metrics.second_eigenvalue`` of a stack of adjacency matrices ``(B, N, N)``."""
    b, n, _ = adj.shape
    if n <= 1:
        return np.zeros(b)
    m = adj.astype(float)
    m[:, np.arange(n), np.arange(n)] = 1.0
    s = 1.0 / np.sqrt(m.sum(axis=2))
    eig = np.linalg.eigvalsh(s[:, :, None] * m * s[:, None, :])
    return np.sort(np.abs(eig), axis=1)[:, -2]


CHUNK_RESULT_KEYS = ("ep", "t_ss", "t_ss_final", "mean_degree", "lambda2", "connected",
                     "n_contacts_moved")
"""The arrays :func:`consensus_on_static_graphs` returns (``ep`` ``(T + 1, B)``, the others
``(B,)``)."""


@register_cache_type
@dataclass(frozen=True)
class ConsensusChunk:
    """Fig. 4: Monte Carlo runs ``lo..hi-1`` of swarm size ``n_robots`` at one range, as
    swarms of one :class:`SwarmSim` (:func:`consensus_on_static_graphs`). Run ``k``'s
    positions come from ``episode_seed(seed, 4_000_000 + n_robots * 1_000 + k)`` alone."""

    seed: int
    n_robots: int
    range_ratio: float
    lo: int
    hi: int
    max_steps: int
    delta: float = CONSENSUS_DELTA

    def positions(self) -> np.ndarray:
        n = self.n_robots
        return np.stack([
            sample_square(np.random.default_rng(episode_seed(self.seed, _index(4, n, k))), n)
            for k in range(self.lo, self.hi)])

    def valid_result(self, result: Any) -> bool:
        """Whether ``result`` (read from a cache file) has the shape of this chunk's
        :meth:`run` output."""
        runs = self.hi - self.lo
        if not (isinstance(result, dict) and set(result) == set(CHUNK_RESULT_KEYS)
                and all(isinstance(v, np.ndarray) for v in result.values())):
            return False
        ep = result["ep"]
        return (ep.ndim == 2 and ep.shape[1] == runs and 1 <= ep.shape[0] <= self.max_steps + 1
                and all(result[k].shape == (runs,) for k in CHUNK_RESULT_KEYS if k != "ep"))

    def run(self) -> dict[str, np.ndarray]:
        side = 2.0 * ROI_HALF_WIDTH_M
        return consensus_on_static_graphs(self.positions(), self.range_ratio * side,
                                          self.max_steps, delta=self.delta)


def fig4_plan(runner: ExperimentRunner, sizes: Sequence[int], range_ratios: Sequence[float],
              runs: int, max_steps: int, delta: float = CONSENSUS_DELTA
              ) -> list[ConsensusChunk]:
    """The chunks of Fig. 4: per size and range, the runs in chunks of at most
    :data:`ROBOTS_PER_BATCH` robots (fixed, so the numbers do not depend on the workers)."""
    if not range_ratios:
        raise ValueError("range_ratios must not be empty")
    plan = []
    for n in sizes:
        chunk = max(1, ROBOTS_PER_BATCH // n)
        for ratio in range_ratios:
            plan += [ConsensusChunk(runner.seed, n, float(ratio), lo, min(lo + chunk, runs),
                                    max_steps, delta) for lo in range(0, runs, chunk)]
    return plan


def fig4_consensus(runner: ExperimentRunner, sizes: Sequence[int] = (25, 50, 100),
                   range_ratios: Sequence[float] = (), runs: int = 1000,
                   max_steps: int = 400, delta: float = CONSENSUS_DELTA
                   ) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Fig. 4: ``(curves, settings)`` rows. ``curves``: n_robots, range_ratio, range_m, step,
    ep_mean, ep_q25, ep_q75 (normalised E_P over the runs). ``settings`` (one per N and
    range): mean degree, steady-state E_P (last step), steps to steady state (per-step-change
    and distance-to-final definitions), lambda2, fraction connected, censored runs.

    The range is ``range_ratio`` times the side of the square (the ROI, 0.9 m). Run ``k``
    of size ``N`` has the same positions at every range (common random numbers). The chunks
    (:func:`fig4_plan`) run on the runner's workers."""
    plan = fig4_plan(runner, sizes, range_ratios, runs, max_steps, delta)
    results = dict(zip(plan, runner.run(plan), strict=True))
    side = 2.0 * ROI_HALF_WIDTH_M
    curves: list[dict[str, Any]] = []
    settings: list[dict[str, Any]] = []
    for n in sizes:
        for ratio in range_ratios:
            parts = [results[c] for c in plan
                     if c.n_robots == n and c.range_ratio == float(ratio)]
            res = _merge_chunks(parts)
            ep = res["ep"]
            q25, q50, q75 = np.quantile(ep, [0.25, 0.5, 0.75], axis=1)
            for t in range(ep.shape[0]):
                curves.append({"n_robots": n, "range_ratio": ratio, "range_m": ratio * side,
                               "step": t, "ep_mean": float(ep[t].mean()),
                               "ep_median": float(q50[t]), "ep_q25": float(q25[t]),
                               "ep_q75": float(q75[t])})
            t_ss = res["t_ss"]
            settings.append({
                "n_robots": n, "range_ratio": ratio, "range_m": ratio * side, "runs": runs,
                "steps_simulated": ep.shape[0] - 1,
                "mean_degree": float(res["mean_degree"].mean()),
                "mean_degree_std": float(res["mean_degree"].std()),
                "ep_initial": float(ep[0].mean()),
                "ep_steady": float(ep[-1].mean()), "ep_steady_std": float(ep[-1].std()),
                "t_ss_mean": float(np.nanmean(t_ss)) if np.isfinite(t_ss).any() else math.nan,
                "t_ss_std": float(np.nanstd(t_ss)) if np.isfinite(t_ss).any() else math.nan,
                "t_ss_censored": int(np.isnan(t_ss).sum()),
                "t_ss_final_mean": float(np.nanmean(res["t_ss_final"])),
                "lambda2_mean": float(res["lambda2"].mean()),
                "frac_connected": float(res["connected"].mean()),
                "robots_moved_by_contacts": float(res["n_contacts_moved"].mean()),
            })
    return curves, settings


def _merge_chunks(parts: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Join chunk results; E_P curves that stopped early are extended with their last value
    (each chunk stops only once all of its runs changed by < delta / 10 per step)."""
    length = max(p["ep"].shape[0] for p in parts)
    eps = [np.concatenate([p["ep"], np.repeat(p["ep"][-1:], length - p["ep"].shape[0], 0)])
           for p in parts]
    out = {k: np.concatenate([p[k] for p in parts]) for k in parts[0] if k != "ep"}
    out["ep"] = np.concatenate(eps, axis=1)
    return out


# --------------------------------------------------------------------------- Figures 5-7


def fig5_plan(runner: ExperimentRunner, runs: int, steps: int, n_robots: int = 40,
              record_every: int = 5) -> list[tuple[dict[str, Any], EpisodeTask]]:
    return [({"controller": "collective", "t_sw": 0, "run": k},
             runner.spec(5, _COLLECTIVE_RADIAL, k, policy="paper", n_robots=n_robots,
                         field="radial", steps=steps, record_every=record_every,
                         radial=True))
            for k in range(runs)]


def fig5_radial(runner: ExperimentRunner, runs: int = 8, steps: int = 1000,
                n_robots: int = 40, record_every: int = 5
                ) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Fig. 5: the full scenario on the radial field. ``(timeseries, radial)`` rows; radial:
    run, time_s, then the robots in every ring of :data:`RADIAL_BINS` (columns named by
    :func:`radial_column`), every run, every recorded step."""
    series, radial = [], []
    for labels, spec in fig5_plan(runner, runs, steps, n_robots, record_every):
        res = runner.episode(spec)
        series += _rows(res, None, run=labels["run"])
        for row, counts in zip(res.rows, res.radial, strict=True):
            radial.append({"run": labels["run"], "time_s": row["time_s"],
                           **{radial_column(b): int(c) for b, c in enumerate(counts)}})
    return series, radial


def radial_column(b: int) -> str:
    """CSV column of radius bin ``b``: ``"n_r0.0-2.5cm"``."""
    return f"n_r{RADIAL_BINS[b] * 100:.1f}-{RADIAL_BINS[b + 1] * 100:.1f}cm"


def fig6_plan(runner: ExperimentRunner, t_sws: Sequence[int], runs: int, steps: int,
              collective_runs: int, n_robots: int = 40, record_every: int = 5
              ) -> list[tuple[dict[str, Any], EpisodeTask]]:
    plan = [({"controller": "individual", "t_sw": t, "run": k},
             runner.spec(6, t, k, policy="individual", n_robots=n_robots, field="radial",
                         steps=steps, t_sw=t, record_every=record_every))
            for t in t_sws for k in range(runs)]
    return plan + fig5_plan(runner, collective_runs, steps, n_robots, record_every)


FIG6_FINAL_KEYS = ("robots_in_roi", "giant_component", "spatial_accuracy_error_norm",
                   "spatial_trueness_error_norm", "spatial_precision_error_norm",
                   "accuracy_error_norm", "coordinate_accuracy_error", "coordinate_mean_m",
                   "robots_outside_giant", "robots_isolated", "precision_error_norm",
                   "giant_precision_error_norm", "components_disagreeing",
                   "time_to_consensus_s", "time_precision_below_threshold_s")


def fig6_control(runner: ExperimentRunner, t_sws: Sequence[int] = (20, 80, 170),
                 runs: int = 5, steps: int = 1000, collective_runs: int = 5,
                 n_robots: int = 40, record_every: int = 5
                 ) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Fig. 6: ``(timeseries, finals)`` of the individualistic control for every ``t_sw`` and
    of the collective method (Fig. 5's episodes)."""
    series, finals = [], []
    for labels, spec in fig6_plan(runner, t_sws, runs, steps, collective_runs, n_robots,
                                  record_every):
        res = runner.episode(spec)
        series += _rows(res, None, **labels)
        finals.append({**labels, **{k: res.final[k] for k in FIG6_FINAL_KEYS}})
    return series, finals


def fig7_plan(runner: ExperimentRunner, runs: int, steps: int, n_robots: int = 40,
              record_every: int = 5) -> list[tuple[dict[str, Any], EpisodeTask]]:
    return [({"run": k}, runner.spec(7, _RAMP, k, policy="paper", n_robots=n_robots,
                                     field="ramp", steps=steps, record_every=record_every))
            for k in range(runs)]


def fig7_ramp(runner: ExperimentRunner, runs: int = 6, steps: int = 1000, n_robots: int = 40,
              record_every: int = 5
              ) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Fig. 7: the full scenario on the ramp field. ``(timeseries, positions)`` rows;
    positions: run, robot, x_m, y_m, estimate, light_true, side (+1 if x > y), offset_m
    (signed distance to the diagonal, (x - y) / sqrt 2)."""
    series, positions = [], []
    for labels, spec in fig7_plan(runner, runs, steps, n_robots, record_every):
        res = runner.episode(spec)
        series += _rows(res, None, **labels)
        light = make_field("ramp")(res.positions)
        for r, ((x, y), z, s) in enumerate(zip(res.positions, res.estimates, light,
                                               strict=True)):
            positions.append({"run": labels["run"], "robot": r, "x_m": float(x),
                              "y_m": float(y), "estimate": float(z), "light_true": float(s),
                              "offset_m": float((x - y) / math.sqrt(2.0))})
    return series, positions


def ramp_split(positions: np.ndarray, min_offset_m: float = 0.05) -> dict[str, float]:
    """How the robots of one swarm sit about the diagonal: fractions off it by more than
    ``min_offset_m``, on the x > y side and on the x < y side."""
    off = (positions[:, 0] - positions[:, 1]) / math.sqrt(2.0)
    return {"off_diagonal": float(np.mean(np.abs(off) > min_offset_m)),
            "side_x_gt_y": float(np.mean(off > 0)), "side_x_lt_y": float(np.mean(off < 0))}

