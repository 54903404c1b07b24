# Subsystem library exported by hlm-train export (format: hlm/library.py); its files are in maze.files/.
library: 1
digest: dd9dce034410a5a90e40a7af119a0d23e75073dae61caa0747461b5ab26ba278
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
    policy: {file: maze.files/c1.0047.zip, sha256: 6a344d48317a14a6f037d6369e0dae977212edaf44cbdc4cf33e9a0dae40cc13}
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
    policy: {file: maze.files/c3.0046.zip, sha256: 0e937dfa495cbc7881f4edd83a9b74f112b7aff9bfc067b048089aca896a43b8}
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
    policy: {file: maze.files/c8.0039.zip, sha256: 9edb10079e3b0ee090129ec9d7a0e55e916fc3d095456194a3186683ce8de5d3}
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
    policy: {file: maze.files/c10.0061.zip, sha256: f3c6b99a35170ad676a4f50c58a3eb9d8beeb4e65c741243bd5d2a66c83dc1bd}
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
    policy: {file: maze.files/c11.0058.zip, sha256: fdaebb6d583a86ff8abbc3165bdb038266193c3e20d5016b67ceb235673e1b31}
    figures:
      estimator: rollouts
      actions: sampled
      value: 1.0
      estimate_rollouts: {successes: 300, trials: 300}
      rollouts: {successes: 300, trials: 300}
      cap: 1.0
      cap_reason: plateau
