# Case 1 flown over MAVLink at 100 Hz: case1.yaml's formation (shifted up 5 m, clear of
# vehicle-sim's ground), graph, drift (67), faults (68), law (9) and k_f = 20, with a
# boundary layer sized for the sampled loop: delta 0.2 (`check` asks >= 0.142 at 100 Hz;
# 0.15 goes unstable while R(t) > ~1.6) and bearings measured one velocity lag ahead
# (lead 0.1 s). The weak mode of B_ff (lambda_min ~ 0.056) and the drift make ||xi||
# swing with sin(t/10), hence the 0.5 m tolerance. Measured: benchmarks/results/2026-12-14-cb630f2/.
name: case1-mavlink
dimension: 3
agents:
  - {id: 1,  role: leader,   target: [2.0, 1.0, 11.0]}
  - {id: 2,  role: leader,   target: [4.0, 1.0, 11.0]}
  # case1.yaml shifted up 5 m (z + 5), so that no vehicle starts on vehicle-sim's ground
  # (z = 0: agents 4 and 9 start there in the paper); bearings and B_ff are unchanged.
  - {id: 3,  role: follower, target: [5.0, 1.0, 9.267949192431],  initial: [5.0, 1.0, 6.0]}
  - {id: 4,  role: follower, target: [4.0, 1.0, 7.535898384862], initial: [4.0, 2.0, 5.0]}
  - {id: 5,  role: follower, target: [2.0, 4.464101615138, 11.0],  initial: [3.0, 2.0, 13.0]}
  - {id: 6,  role: follower, target: [4.0, 4.464101615138, 11.0],  initial: [3.0, 5.0, 9.0]}
  - {id: 7,  role: follower, target: [1.0, 2.732050807569, 11.0],  initial: [1.0, 0.0, 12.0]}
  - {id: 8,  role: follower, target: [1.0, 1.0, 9.267949192431],  initial: [3.0, -1.0, 8.0]}
  - {id: 9,  role: follower, target: [2.0, 1.0, 7.535898384862], initial: [4.0, -3.0, 5.0]}
  - {id: 10, role: follower, target: [5.0, 2.732050807569, 11.0],  initial: [7.0, 0.0, 7.0]}
# M = 18: both hexagons' perimeters without the leader-leader edge, plus a fan from
# the leaders (a hexagon with only its long diagonals would be flexible: B_ff singular).
edges: [[2, 10], [10, 6], [6, 5], [5, 7], [7, 1], [2, 3], [3, 4], [4, 9], [9, 8], [8, 1],
        [1, 10], [1, 6], [2, 5], [2, 7], [1, 3], [1, 4], [2, 9], [2, 8]]
protocol:
  law: fault_tolerant               # (9) with our boundary layer: R zeta / max(||zeta||, delta)^2
  gain: 20.0                        # k_f, the paper's value
  delta: 0.2                        # sized for 100 Hz and R(t) up to 2 (see above), not 0.03
  bound: "1 + sin(t/10)**2"         # R(t) = phi~^2 + f~^2, (10)/(69), non-negative
control:
  rate_hz: 100
  max_speed: 5.0
  tolerance: 0.5                    # the sampled loop's swing reaches ~0.6 m (see above)
  link_timeout: 1.0
  grace: 5.0
  lead: 0.1                         # s: bearings from positions predicted by the vehicle's velocity lag
simulation:
  nonlinearity:                     # phi_i, eq. (67)
    - "sin(i*px*pi/10)*sin(t/10)/3"
    - "-sin(i*py*pi/10)*sin(t/10)/3"
    - "cos(i*pz*pi/10)*sin(t/10)/3"
  fault:                            # f_i, eq. (68)
    - "sin(t+(i-1)*pi/15)/3"
    - "cos(t+(i-1)*pi/15)/3"
    - "-cos(t+(i-1)*pi/15)/3"
  delay: 0.0
vehicles:
  base_port: 14540
  px4_base_port: 14580
bus:
  prefix: gcs_bearing/case1-mavlink
  zenoh: {mode: peer, listen: ["tcp/127.0.0.1:7447"], connect: []}
