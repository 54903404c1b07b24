# Subsystem library exported by hlm-train export (format: hlm/library.py); its files are in lab.files/.
library: 1
digest: 68b10500eb2ffee910ee1057a876d9503ca4464df66a566fcecbb38ebf559cec
environment: {kind: gridworld, map_sha256: b1bc95c120d9a23ab9ea6847291d2377e47375f7b1dca237a9267a250954d055, slip: 0.1}
subsystems:
  c0:
    entry:
      start:
      - [1, 1, 0]
    exit:
      start_south_door:
      - [3, 5, 0]
    horizon: 100
    steps: 25088
    policy: {file: lab.files/c0.0001.npz, sha256: 9b018d310d21b3549f8fd8d37ae1c746c2e5d787ed4fca914f8293bff0c09e22}
    figures:
      estimator: exact
      actions: greedy
      value: 0.9287951650258022
      exact_values:
      - {state: [1, 1, 0], value: 0.9287951650258022}
  c1:
    entry:
      start:
      - [1, 1, 0]
    exit:
      start_east_door:
      - [5, 2, 1]
    horizon: 100
    steps: 100352
    policy: {file: lab.files/c1.0022.npz, sha256: 1dee429a5e37e1623e23cdb4c7f4c6720203acd3e1bf7d4623f94f6aaa6b6605}
    figures:
      estimator: exact
      actions: greedy
      value: 0.9641003395503327
      exact_values:
      - {state: [1, 1, 0], value: 0.9641003395503327}
  c2:
    entry:
      start_east_door:
      - [5, 2, 1]
    exit:
      middle_door:
      - [10, 5, 1]
    horizon: 100
    steps: 0
    policy: {file: lab.files/c2.0000.npz, sha256: ac0c3d597861f3fb34e53f7fe2ff7348b2b5dc702ebb699f00471ea62c1f6328}
    figures:
      estimator: exact
      actions: greedy
      value: 0.00010284535132835581
      exact_values:
      - {state: [5, 2, 1], value: 0.00010284535132835581}
  c3:
    entry:
      start_east_door:
      - [5, 2, 1]
    exit:
      right_door:
      - [14, 5, 1]
    horizon: 100
    steps: 150528
    policy: {file: lab.files/c3.0016.npz, sha256: b76585ba2a8fd1cacc8651bf40512d2ccd3287b7379f6083bf1eba27fb0dd5e7}
    figures:
      estimator: exact
      actions: greedy
      value: 0.9975341570831872
      exact_values:
      - {state: [5, 2, 1], value: 0.9975341570831872}
  c4:
    entry:
      start_south_door:
      - [3, 5, 0]
    exit:
      lava_lower_door:
      - [5, 10, 1]
    horizon: 100
    steps: 100352
    policy: {file: lab.files/c4.0007.npz, sha256: 98319bcef9ba9a9c24e18c1e8b8543a16863fe32deb6ba6e335e7ea4d541952b}
    figures:
      estimator: exact
      actions: greedy
      value: 0.894564154238059
      exact_values:
      - {state: [3, 5, 0], value: 0.894564154238059}
      cap: 0.894564154238059
      cap_reason: plateau
  c5:
    entry:
      lava_lower_door:
      - [5, 10, 1]
    exit:
      lava_exit_door:
      - [3, 15, 1]
    horizon: 100
    steps: 25088
    policy: {file: lab.files/c5.0004.npz, sha256: 1d3a204effa8be6c8ab91e9ae7ddded37cd9f698df8a7bad9c8a14d7f3d0da11}
    figures:
      estimator: exact
      actions: greedy
      value: 0.9924950583982194
      exact_values:
      - {state: [5, 10, 1], value: 0.9924950583982194}
  c6:
    entry:
      middle_door:
      - [10, 5, 1]
    exit:
      middle_bottom:
      - [10, 13, 1]
    horizon: 100
    steps: 0
    policy: {file: lab.files/c6.0000.npz, sha256: 7fd00cbafb8702f02618a89a6db917970a4ae016bb2c93a51c9f49aa271ff574}
    figures:
      estimator: exact
      actions: greedy
      value: 0.05278138464909879
      exact_values:
      - {state: [10, 5, 1], value: 0.05278138464909879}
  c7:
    entry:
      middle_bottom:
      - [10, 13, 1]
    exit:
      middle_door_north:
      - [10, 5, 3]
    horizon: 100
    steps: 0
    policy: {file: lab.files/c7.0000.npz, sha256: a06a6eebf3a5a628e7379f4f4377e58e639c52e79631ca347fc1384163f5ef73}
    figures:
      estimator: exact
      actions: greedy
      value: 1.814198598032798e-06
      exact_values:
      - {state: [10, 13, 1], value: 1.814198598032798e-06}
  c8:
    entry:
      right_door:
      - [14, 5, 1]
    exit:
      right_exit_door:
      - [16, 15, 1]
    horizon: 100
    steps: 25088
    policy: {file: lab.files/c8.0008.npz, sha256: 39311277265793f547c33e2a2fc654ac6b7ac09c1b40364b87aab8b56b6c1370}
    figures:
      estimator: exact
      actions: greedy
      value: 0.9919042129873592
      exact_values:
      - {state: [14, 5, 1], value: 0.9919042129873592}
  c9:
    entry:
      lava_exit_door:
      - [3, 15, 1]
    exit:
      goal:
      - [1, 18, 0]
      - [1, 18, 1]
      - [1, 18, 2]
      - [1, 18, 3]
    horizon: 100
    steps: 25088
    policy: {file: lab.files/c9.0005.npz, sha256: bc27ea74cba16614c6ca17bcb2b7abc694f3dc05843a13eaf76b39715a3d0816}
    figures:
      estimator: exact
      actions: greedy
      value: 0.9999954663732764
      exact_values:
      - {state: [3, 15, 1], value: 0.9999954663732764}
  c10:
    entry:
      right_exit_door:
      - [16, 15, 1]
    exit:
      corridor:
      - [10, 17, 2]
    horizon: 100
    steps: 75264
    policy: {file: lab.files/c10.0021.npz, sha256: 292ba77004dbdbd3b8b9205817f8e19ec7a3f48f4d29745f0f4dcce37e99a5bb}
    figures:
      estimator: exact
      actions: greedy
      value: 0.9990349624302854
      exact_values:
      - {state: [16, 15, 1], value: 0.9990349624302854}
  c11:
    entry:
      corridor:
      - [10, 17, 2]
    exit:
      goal:
      - [1, 18, 0]
      - [1, 18, 1]
      - [1, 18, 2]
      - [1, 18, 3]
    horizon: 100
    steps: 25088
    policy: {file: lab.files/c11.0017.npz, sha256: 15bf1cdf2456675cff8e63d8191ab48fa449f155bc0f7091007daeb2796332f5}
    figures:
      estimator: exact
      actions: greedy
      value: 0.9999575196527967
      exact_values:
      - {state: [10, 17, 2], value: 0.9999575196527967}
