"""From simulation to robot: policies as Kilobot firmware (``kilo-env export``).

- :mod:`~kilo_env.firmware.contract`: the observation contract (the robot's integer
  observation, its decoding into the env's floats, the controller's 16-bit draws);
- :mod:`~kilo_env.firmware.export`: a policy (``paper`` or ``ppo:DIR``) as a kilolib project
  (C templates in ``c/``, generated ``ke_config.h`` and ``ke_weights.h``, Makefile, README);
- :mod:`~kilo_env.firmware.qnet`: a PPO actor as an integer network and its numpy reference;
- :mod:`~kilo_env.firmware.robot`: a Python twin of the firmware's control step;
- :mod:`~kilo_env.firmware.build`: host, ATmega328P and simavr builds and runs, sizes, stack;
- :mod:`~kilo_env.firmware.replay`: recorded env trajectories through the C and its twins;
- :mod:`~kilo_env.firmware.cli`: the ``export`` sub-command.

See docs/FIRMWARE.md.
"""
