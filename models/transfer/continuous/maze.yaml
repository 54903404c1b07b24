# Subsystem library exported by hlm-train export (format: hlm/library.py); its files are in maze.files/.
library: 1
environment: {kind: point-maze, map_sha256: b1bc95c120d9a23ab9ea6847291d2377e47375f7b1dca237a9267a250954d055, gymnasium_robotics: 1.4.2,
  mujoco: 4.1.0}
state: [x, y, vx, vy]
subsystems:
  c1:
    entry:
      start:
        region:
        - {ball: [x, y], center: [1.5, 1.5], radius: 0.5}
        - {ball: [vx, vy], center: [0.0, 0.0], radius: 0.5}
    exit:
      start_east_door:
        region:
        - {ball: [x, y], center: [5.5, 2.5], radius: 0.5}
        - {ball: [vx, vy], center: [0.0, 0.0], radius: 0.5}
    horizon: 300
    steps: 175616
    policy: {file: maze.files/c1.0047.zip, sha256: 46f0a6f5a5c609f9f0d97d971a3be1c99e97a0746ea9da3a130a670dab4c2c7a}
    figures:
      estimator: rollouts
      actions: sampled
      value: 1.0
      estimate_rollouts: {successes: 300, trials: 300}
      rollouts: {successes: 300, trials: 300}
  c3:
    entry:
      start_east_door:
        region:
        - {ball: [x, y], center: [5.5, 2.5], radius: 0.5}
        - {ball: [vx, vy], center: [0.0, 0.0], radius: 0.5}
    exit:
      right_door:
        region:
        - {ball: [x, y], center: [14.5, 5.5], radius: 0.5}
        - {ball: [vx, vy], center: [0.0, 0.0], radius: 0.5}
    horizon: 300
    steps: 250880
    policy: {file: maze.files/c3.0046.zip, sha256: 199066b92ce0d2837226c1e07fb490da346a005d572ae657636723cacf3d4382}
    figures:
      estimator: rollouts
      actions: sampled
      value: 0.9966666666666667
      estimate_rollouts: {successes: 299, trials: 300}
      rollouts: {successes: 296, trials: 300}
      cap: 0.9966666666666667
      cap_reason: plateau
  c8:
    entry:
      right_door:
        region:
        - {ball: [x, y], center: [14.5, 5.5], radius: 0.5}
        - {ball: [vx, vy], center: [0.0, 0.0], radius: 0.5}
    exit:
      right_exit_door:
        region:
        - {ball: [x, y], center: [16.5, 15.5], radius: 0.5}
        - {ball: [vx, vy], center: [0.0, 0.0], radius: 0.5}
    horizon: 300
    steps: 376320
    policy: {file: maze.files/c8.0039.zip, sha256: 2b437f24a247f21c1b069c41539cac1b14460eb6d167b0940b5a5c223b06b2db}
    figures:
      estimator: rollouts
      actions: sampled
      value: 0.9533333333333334
      estimate_rollouts: {successes: 286, trials: 300}
      rollouts: {successes: 270, trials: 300}
      cap: 0.9533333333333334
      cap_reason: plateau
  c10:
    entry:
      right_exit_door:
        region:
        - {ball: [x, y], center: [16.5, 15.5], radius: 0.5}
        - {ball: [vx, vy], center: [0.0, 0.0], radius: 0.5}
    exit:
      corridor:
        region:
        - {ball: [x, y], center: [10.5, 17.5], radius: 0.5}
        - {ball: [vx, vy], center: [0.0, 0.0], radius: 0.5}
    horizon: 300
    steps: 275968
    policy: {file: maze.files/c10.0061.zip, sha256: 27e541369aa25a9c8a5ac622546218a7c85b0e838fbf44e661b9036bb57c9d4f}
    figures:
      estimator: rollouts
      actions: sampled
      value: 1.0
      estimate_rollouts: {successes: 300, trials: 300}
      rollouts: {successes: 300, trials: 300}
      cap: 1.0
      cap_reason: plateau
  c11:
    entry:
      corridor:
        region:
        - {ball: [x, y], center: [10.5, 17.5], radius: 0.5}
        - {ball: [vx, vy], center: [0.0, 0.0], radius: 0.5}
    exit:
      goal:
        region:
        - {ball: [x, y], center: [1.5, 18.5], radius: 0.5}
        - {ball: [vx, vy], center: [0.0, 0.0], radius: 0.5}
    horizon: 300
    steps: 351232
    policy: {file: maze.files/c11.0058.zip, sha256: 43a67fb01426ae63d1eace858c4268b05483e33a339cbf67a92477cd5038de91}
    figures:
      estimator: rollouts
      actions: sampled
      value: 1.0
      estimate_rollouts: {successes: 300, trials: 300}
      rollouts: {successes: 300, trials: 300}
      cap: 1.0
      cap_reason: plateau
