"""MAPPO on a kilo_env task with BenchMARL's own Experiment (kilo_env.benchmarl_tasks).

    pip install -c constraints-cpu.txt -e ".[benchmarl]"
    python examples/benchmarl_mappo.py [--frames 6000] [--robots 10] [--task KILOBOTS_RANDOM]

A short run by default (a few minutes on 2 cores); raise --frames for a real one. The logs
(csv) and checkpoints go to --out.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch
from benchmarl.algorithms import MappoConfig
from benchmarl.experiment import Experiment, ExperimentConfig
from benchmarl.models import MlpConfig

from kilo_env.benchmarl_tasks import KiloTask


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", default="KILOBOTS", choices=[t.name for t in KiloTask])
    parser.add_argument("--robots", type=int, default=10)
    parser.add_argument("--cycles", type=int, default=200, help="episode length (max_cycles)")
    parser.add_argument("--swarms", type=int, default=10, help="swarms stepped together")
    parser.add_argument("--frames", type=int, default=6000, help="total swarm steps")
    parser.add_argument("--out", type=Path, default=Path("out/benchmarl"))
    args = parser.parse_args()
    torch.set_num_threads(1)  # tiny networks: one thread is fastest on a small CPU

    # the kilo_env part: one line
    task = KiloTask[args.task].get_task(config={"n_robots": args.robots,
                                                 "max_cycles": args.cycles})
    config = ExperimentConfig.get_from_yaml()  # BenchMARL's defaults, made small
    config.max_n_frames = args.frames
    config.on_policy_n_envs_per_worker = args.swarms
    config.on_policy_collected_frames_per_batch = args.swarms * args.cycles
    config.on_policy_minibatch_size = args.swarms * args.cycles // 4
    config.on_policy_n_minibatch_iters = 4
    config.evaluation, config.render, config.loggers = False, False, ["csv"]
    args.out.mkdir(parents=True, exist_ok=True)
    config.save_folder = str(args.out)
    experiment = Experiment(task=task, algorithm_config=MappoConfig.get_from_yaml(),
                            model_config=MlpConfig.get_from_yaml(), seed=0, config=config)
    experiment.run()
    print(f"{experiment.total_frames} frames in {experiment.n_iters_performed} iterations; "
          f"logs in {experiment.folder_name}")


if __name__ == "__main__":
    main()
