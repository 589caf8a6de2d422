# Case 2 of the paper (section V-B): case 1's formation, graph, faults (68) and law (9)
# with a delayed drift, eq. (70) evaluated at p_i(t - tau), history p(s) = p(0) for s < 0.
# The paper runs tau in {0.5, 1.5, 3, 5} s; this file sets 1.5 s and
# `gcs-bearing simulate configs/case2.yaml --delay TAU` (repeatable) overrides it.
name: case2
dimension: 3
agents:
  - {id: 1,  role: leader,   target: [2.0, 1.0, 6.0]}
  - {id: 2,  role: leader,   target: [4.0, 1.0, 6.0]}
  # z = 4.267949 is 6 - sqrt(3), z = 2.535898 is 6 - 2 sqrt(3); y likewise with 1 + sqrt(3), 1 + 2 sqrt(3)
  - {id: 3,  role: follower, target: [5.0, 1.0, 4.267949192431123],  initial: [5.0, 1.0, 1.0]}
  - {id: 4,  role: follower, target: [4.0, 1.0, 2.5358983848622456], initial: [4.0, 2.0, 0.0]}
  - {id: 5,  role: follower, target: [2.0, 4.464101615137754, 6.0],  initial: [3.0, 2.0, 8.0]}
  - {id: 6,  role: follower, target: [4.0, 4.464101615137754, 6.0],  initial: [3.0, 5.0, 4.0]}
  - {id: 7,  role: follower, target: [1.0, 2.732050807568877, 6.0],  initial: [1.0, 0.0, 7.0]}
  - {id: 8,  role: follower, target: [1.0, 1.0, 4.267949192431123],  initial: [3.0, -1.0, 3.0]}
  - {id: 9,  role: follower, target: [2.0, 1.0, 2.5358983848622456], initial: [4.0, -3.0, 0.0]}
  - {id: 10, role: follower, target: [5.0, 2.732050807568877, 6.0],  initial: [7.0, 0.0, 2.0]}
# M = 18: both hexagons' perimeters without the leader-leader edge, plus a fan from
# the leaders (a hexagon with only its long diagonals would be flexible: B_ff singular).
edges: [[2, 10], [10, 6], [6, 5], [5, 7], [7, 1], [2, 3], [3, 4], [4, 9], [9, 8], [8, 1],
        [1, 10], [1, 6], [2, 5], [2, 7], [1, 3], [1, 4], [2, 9], [2, 8]]
protocol:
  law: fault_tolerant               # (9) with our boundary layer: R zeta / max(||zeta||, delta)^2
  gain: 20.0                        # k_f, the paper's value; (23) is sufficient and fails here (see check)
  delta: 0.03                       # boundary layer of the regularised (9) (not in the paper)
  # R = phi~^2 + f~^2 = 1 + 1 (eq. (10)): every component of (70) and of (68) is at most 1/3,
  # so ||phi_i|| <= 1/sqrt(3) <= 1 and ||f_i|| <= 1/sqrt(3) <= 1, as the paper says.
  bound: 2.0
control:
  rate_hz: 50
  max_speed: 5.0
  tolerance: 0.05
simulation:
  nonlinearity:                     # phi_i(p_i(t - tau)), eq. (70): px, py, pz are delayed
    - "sin(i*px*pi/2)/3"
    - "-sin(i*py*pi/2)/3"
    - "cos(i*pz*pi/2)/3"
  fault:                            # f_i, eq. (68)
    - "sin(t+(i-1)*pi/15)/3"
    - "cos(t+(i-1)*pi/15)/3"
    - "-cos(t+(i-1)*pi/15)/3"
  delay: 1.5                        # tau, s (the paper: 0.5, 1.5, 3, 5)
vehicles:
  base_port: 14540
bus:
  prefix: gcs_bearing/case2
  zenoh: {mode: peer, listen: ["tcp/127.0.0.1:7447"], connect: []}
